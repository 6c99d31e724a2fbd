"""The one error type raised for bad scene input."""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

_MARKER = "SceneError: "


class SceneError(ValueError):
    """A scenario or map file that cannot become a scene graph.

    The message always names the offending file and the problem, so that a
    failure in a worker process can be reported as one line in a summary.
    """

    def __init__(self, path: Union[str, Path], problem: Optional[str] = None) -> None:
        if problem is None:
            # one argument: the error's own message back (unpickling), or a DataLoader worker's
            # re-raise, whose message is the worker's whole traceback: keep the error's line
            text = str(path)
            line = next((ln for ln in reversed(text.splitlines()) if _MARKER in ln), text.strip())
            path, _, problem = line.split(_MARKER, 1)[-1].partition(": ")
        self.path = str(path)
        self.problem = " ".join(str(problem).split())       # one line, whatever the cause said
        super().__init__(f"{self.path}: {self.problem}")
