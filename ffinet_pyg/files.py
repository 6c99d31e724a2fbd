"""Files written so that a crash never leaves one half-written: a temp file in the same folder,
then a rename over the target (atomic on POSIX file systems)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Union

import torch

PathLike = Union[str, Path]


def atomic_torch_save(obj, path: PathLike) -> None:
    """``torch.save`` to a temp file in the same folder, then rename over ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_text(text: str, path: PathLike) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def cannot_write_in(folder: PathLike) -> "str | None":
    """Why a file cannot be created in the existing ``folder`` (None: it can), found by creating and
    removing a small temp file there. Asking ``os.access`` is not enough: it says yes to root
    whatever the mode bits, and nothing of a read-only mount or a full disk."""
    import tempfile

    try:
        fd, name = tempfile.mkstemp(prefix=".ffinet-write-test-", dir=folder)
    except OSError as exc:
        return exc.strerror or str(exc)
    os.close(fd)
    os.unlink(name)
    return None
