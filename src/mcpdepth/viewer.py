"""A local 3D viewer of ``predict``'s outputs, on viser: the point cloud, the rig's cameras, the frames.

:class:`Viewer` serves one output folder (``depth.npy``, ``confidence.npy``, ``points.ply``, and
``measured.png`` where the prediction was completed), or a sequence's folder of such frame folders. It shows
the coloured point cloud in the reference camera's frame (y down, so the viewer's up is -y), the rig's
cameras as spheres with their names (from ``rig_refined.json`` in the folder, or a rig file), a confidence
threshold, a measured-only switch, each pair's own cloud to switch on (where ``predict --pairs`` wrote
``pairs.npz``) and, for a sequence, a frame slider. It binds to ``127.0.0.1`` unless told
otherwise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["Viewer", "frame_folders", "load_frame"]

#: one colour per pair's own cloud, so that overlapping pairs can be told apart
_PAIR_COLORS = ((230, 25, 75), (60, 180, 75), (0, 130, 200), (245, 130, 48), (145, 30, 180), (70, 240, 240),
                (240, 50, 230), (210, 245, 60))


def frame_folders(folder: str | Path) -> list[Path]:
    """The output folders under ``folder``: itself when it holds ``depth.npy``, else its sub-folders that do
    (a sequence's ``OUT/<frame>/``, in name order)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("not a folder", str(folder))
    if (folder / "depth.npy").is_file():
        return [folder]
    frames = sorted(p for p in folder.iterdir() if p.is_dir() and (p / "depth.npy").is_file())
    if not frames:
        raise InputError("no predict outputs here (depth.npy, or frame folders holding one)", str(folder))
    return frames


def load_frame(folder: Path) -> dict[str, np.ndarray]:
    """``points`` ``(N, 3)``, ``colors`` ``(N, 3)`` uint8, ``confidence`` ``(N,)`` and ``measured`` ``(N,)`` bool
    of one output folder: the PLY's points are the known pixels of ``depth.npy`` in row order."""
    from .io.images import read_image
    from .io.ply import read_ply

    depth = np.load(folder / "depth.npy")
    known = depth > 0
    points, colors = read_ply(folder / "points.ply")
    if len(points) != int(known.sum()):
        raise InputError(f"points.ply has {len(points)} points but depth.npy {int(known.sum())} known pixels", str(folder))
    conf = np.load(folder / "confidence.npy")[known] if (folder / "confidence.npy").is_file() else np.ones(len(points))
    measured = (read_image(folder / "measured.png", color=False)[known] == 255 if (folder / "measured.png").is_file()
                else np.ones(len(points), bool))
    if colors is None:
        colors = np.full((len(points), 3), 200, np.uint8)
    out = {"points": points, "colors": colors, "confidence": conf.astype(np.float32), "measured": measured}
    if (folder / "pairs.npz").is_file():
        from .geometry.erp import ERP
        from .pipeline import range_to_points

        with np.load(folder / "pairs.npz") as z:
            grid = ERP(*depth.shape)
            out["pairs"] = {name: range_to_points(z[name], grid)[0] for name in z.files}
    return out


def _rig_for(folder: Path, rig_path: str | Path | None):
    from .rig import load_rig

    path = Path(rig_path) if rig_path is not None else folder / "rig_refined.json"
    return load_rig(path) if path.is_file() else None


class Viewer:
    """Serve ``folder`` at ``http://host:port`` (``port`` 0: one the system picks; :attr:`url` says which)."""

    def __init__(self, folder: str | Path, host: str = "127.0.0.1", port: int = 8080, rig: str | Path | None = None,
                 max_points: int = 600_000):
        import viser

        self.folders = frame_folders(folder)
        self.max_points = int(max_points)
        self._cache: dict[int, dict[str, np.ndarray]] = {}
        self.server = viser.ViserServer(host=host, port=int(port), verbose=False)
        self.url = f"http://{host}:{self.server.get_port()}"
        scene, gui = self.server.scene, self.server.gui
        scene.set_up_direction("-y")  # the reference camera's frame: y points down
        # start a little above and behind the reference camera, looking ahead and down (inside a room)
        self.server.initial_camera.position = (0.0, -1.0, -1.5)
        self.server.initial_camera.look_at = (0.0, 0.4, 2.0)
        self.server.initial_camera.up = (0.0, -1.0, 0.0)
        self.frame = gui.add_slider("frame", 0, max(len(self.folders) - 1, 0), 1, 0, visible=len(self.folders) > 1)
        self.threshold = gui.add_slider("confidence ≥", 0.0, 1.0, 0.01, 0.0)
        self.measured_only = gui.add_checkbox("measured pixels only", False)
        self.point_size = gui.add_slider("point size", 0.002, 0.05, 0.001, 0.01)
        self.info = gui.add_markdown("")
        pair_names = sorted(self.frame_data(0).get("pairs", {}))
        with gui.add_folder("pairs", visible=bool(pair_names)):
            self.pair_toggles = {name: gui.add_checkbox(name, False) for name in pair_names}
        for handle in (self.frame, self.threshold, self.measured_only, self.point_size, *self.pair_toggles.values()):
            handle.on_update(lambda _: self.refresh())
        self._pair_clouds: dict = {}
        self.cameras = self._add_cameras(_rig_for(Path(folder), rig))
        self.refresh()

    def _add_cameras(self, rig) -> list[str]:
        if rig is None:
            return []
        ref = rig.reference_camera
        r_ref, c_ref = np.asarray(ref.rotation, np.float64), np.asarray(ref.position, np.float64)
        names = []
        for cam in rig.cameras:
            p = (np.asarray(cam.position, np.float64) - c_ref) @ r_ref  # into the reference camera's frame
            color = (230, 60, 40) if cam.name == ref.name else (40, 120, 230)
            self.server.scene.add_icosphere(f"/cameras/{cam.name}", radius=0.03, color=color, position=tuple(p))
            self.server.scene.add_label(f"/cameras/{cam.name}/label", cam.name, position=(0.0, -0.06, 0.0))
            names.append(cam.name)
        return names

    def frame_data(self, index: int) -> dict[str, np.ndarray]:
        if index not in self._cache:
            self._cache = {index: load_frame(self.folders[index])}  # one frame in memory at a time
        return self._cache[index]

    def visible_points(self) -> tuple[np.ndarray, np.ndarray]:
        """The points (and colours) the current settings show, thinned evenly to ``max_points``."""
        data = self.frame_data(int(self.frame.value))
        keep = data["confidence"] >= float(self.threshold.value)
        if self.measured_only.value:
            keep &= data["measured"]
        idx = np.flatnonzero(keep)
        if len(idx) > self.max_points:
            idx = idx[:: int(np.ceil(len(idx) / self.max_points))]
        return data["points"][idx], data["colors"][idx]

    def refresh(self) -> None:
        points, colors = self.visible_points()
        self.server.scene.add_point_cloud("/fused", points.astype(np.float32), colors,
                                          point_size=float(self.point_size.value))
        name = self.folders[int(self.frame.value)].name
        self.info.content = f"**{name}**: {len(points):,} points shown"
        self.shown = len(points)
        pairs = self.frame_data(int(self.frame.value)).get("pairs", {})
        self.pairs_shown = {}
        for i, (pair, toggle) in enumerate(self.pair_toggles.items()):
            if not toggle.value:  # switched off: nothing sent to the browser
                if pair in self._pair_clouds:
                    self._pair_clouds.pop(pair).remove()
                self.pairs_shown[pair] = 0
                continue
            pts = pairs.get(pair, np.zeros((0, 3), np.float32))
            if len(pts) > self.max_points:
                pts = pts[:: int(np.ceil(len(pts) / self.max_points))]
            self._pair_clouds[pair] = self.server.scene.add_point_cloud(
                f"/pairs/{pair}", pts.astype(np.float32), _PAIR_COLORS[i % len(_PAIR_COLORS)],
                point_size=float(self.point_size.value))
            self.pairs_shown[pair] = len(pts)

    def stop(self) -> None:
        self.server.stop()
