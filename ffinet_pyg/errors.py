"""Errors a command turns into one ``error: ...`` line."""

from __future__ import annotations


class UserError(Exception):
    """A problem with what the user asked for (a flag, a path, a device); the command prints it
    and exits 2."""
