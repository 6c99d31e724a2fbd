"""Output-path checks, made before any work so that a bad path costs nothing."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import UserError
from ..files import cannot_write_in


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _check_writable_under(path: Path, flag: str) -> None:
    base = _nearest_existing(path.parent if not path.exists() else path)
    if not base.is_dir():
        raise UserError(f"{flag} {path}: {base} is a file, not a folder")
    why = cannot_write_in(base)
    if why is not None:
        raise UserError(f"{flag} {path}: cannot write in {base} ({why})")


def check_output_dir(path, flag: str = "--out") -> Path:
    """``path`` can be a folder we write into: not an existing file, under a writable folder.
    Checked before any work, so a bad path costs nothing."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{flag} {path}: is a file; a folder is expected")
    _check_writable_under(path, flag)
    return path


def check_output_file(path, flag: str = "--out") -> Path:
    """``path`` can be written as a file: not an existing folder, under a writable folder."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{flag} {path}: is a folder; a file name is expected")
    if path.exists() and not os.access(path, os.W_OK):
        raise UserError(f"{flag} {path}: exists and is not writable")
    _check_writable_under(path.parent if str(path.parent) else Path("."), flag)
    return path
