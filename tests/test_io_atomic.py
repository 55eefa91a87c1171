"""Atomic writes: nothing half-written, and files get ordinary permissions."""

import os
import stat

import pytest

from mcpdepth.io.atomic import atomic_path, write_text_atomic


def test_written_file_has_umask_permissions(tmp_path):
    path = write_text_atomic(tmp_path / "a.txt", "x")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask


def test_failed_write_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "b.npy") as tmp:
            tmp.write_bytes(b"partial")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
