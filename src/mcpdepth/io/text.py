"""Reading small text files (rig files, calibrations) with one-line errors naming the file."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError


def read_text_file(path: str | Path, what: str) -> str:
    """The text of ``path``; InputError ``"<what> not found"`` / ``"cannot read <what>"`` otherwise."""
    path = Path(path)
    try:
        return path.read_text()
    except FileNotFoundError:
        raise InputError(f"{what} not found", str(path)) from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read {what} ({e.__class__.__name__})", str(path)) from None
