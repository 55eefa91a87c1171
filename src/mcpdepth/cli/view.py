"""``mcpdepth view OUT``: a local 3D viewer of predict's outputs (:mod:`mcpdepth.viewer`)."""

from __future__ import annotations

import time
from pathlib import Path


def add_parser(subparsers):
    p = subparsers.add_parser("view", help="look at predict's outputs in 3D (a local web viewer)",
                              description="Serve the point cloud of a predict output folder, or of a sequence's frame "
                                          "folders, in a local web viewer (viser), with the rig's cameras, a confidence "
                                          "threshold, a measured-only switch and a frame slider. Ctrl-C stops it.")
    p.add_argument("folder", type=Path, help="predict's --out folder (or a sequence's, holding frame folders)")
    p.add_argument("--rig", type=Path, default=None, help="rig file for the cameras (default: rig_refined.json there)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="port (0: any free one)")
    p.set_defaults(func=run)
    return p


def serve(folder: Path, host: str = "127.0.0.1", port: int = 8080, rig: Path | None = None) -> int:
    from ..viewer import Viewer

    viewer = Viewer(folder, host=host, port=port, rig=rig)
    print(f"viewer of {folder} at {viewer.url} (Ctrl-C stops it)", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()
    return 0


def run(args) -> int:
    return serve(args.folder, args.host, args.port, args.rig)
