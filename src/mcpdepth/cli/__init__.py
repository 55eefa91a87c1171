"""The ``mcpdepth`` command. Each subcommand lives in its own module of this package and exposes
``add_parser(subparsers)`` (which sets ``func``); bad input raises InputError, printed as one line, exit 2."""

from __future__ import annotations

import argparse
import importlib
import sys

from ..errors import InputError

#: subcommand modules, in the order ``mcpdepth --help`` lists them
COMMANDS = ["demo", "predict", "view", "evaluate", "convert", "rig", "synth", "train", "prepare", "export_onnx",
            "weights"]


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    parser = argparse.ArgumentParser(prog="mcpdepth", description="Metric omnidirectional depth from calibrated 360° camera rigs (MCPDepth).")
    parser.add_argument("--version", action="version", version=f"mcpdepth {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as e:
            if e.name == f"{__name__}.{name}":
                continue  # command not built yet
            raise
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:
        # KEY=VALUE overrides may follow options (``train stereo --config F optim.lr=1e-4``)
        if hasattr(args, "overrides") and all("=" in e and not e.startswith("-") for e in extra):
            args.overrides = list(args.overrides) + extra
        else:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except InputError as e:
        print(f"mcpdepth {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mcpdepth {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
