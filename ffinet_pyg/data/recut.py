r"""Real scenes re-cut at earlier current steps: more real forecasting windows from the same files.

An Argoverse 2 scenario is 11 s at 10 Hz: steps 0-49 observed, the current step :math:`T - 1 = 49`,
steps 50-109 the 6 s future. Every track of it is real from step 0 to step 109, so the same file
also holds the window whose current step is an earlier :math:`c` (:math:`0 \le c \le 49`): steps
:math:`0 .. c` observed (:math:`c + 1` of them), :math:`c + 1 .. c + 60` its future. Re-cut at
:math:`c`, a scenario becomes one of the same format whose step :math:`t` is the source's step
:math:`t + c - 49`:

- steps before the source's first (:math:`t < 49 - c`) hold no row: every track's history is at
  most :math:`c + 1` steps, as for a track begun :math:`(c + 1) / 10` s before the current step;
- the source's steps after :math:`c + 60` are dropped;
- ``observed`` is :math:`t < 50`; the timestamps move by :math:`c - 49` steps; the scenario id
  (and the folder) is ``<source id>-c<c>``;
- the focal track stays focal; it must be seen at :math:`c` and over the 60 steps after it (av2's
  focal tracks are seen over all 110 steps);
- a scored track that is not seen at :math:`c` or over its whole new future becomes unscored (av2
  scores only tracks with the whole window); every other category stays.

The map archive is the same city map, copied beside the new scenario file. Nothing else changes, so
every command of the package reads a re-cut folder as any other scenario folder.

What a re-cut window is and is not: its agents, map and futures are real, but its windows overlap
(the 6 s future of the window at :math:`c = 39` is the source's steps 40-99, most of which the
source's own window at 49 also scores), and every track is young (at most :math:`c + 1` steps seen).
Its figures are more real samples of the same few scenes, not independent scenes.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import List, Union

import numpy as np

from .av2_reader import FOCAL_TRACK, SCORED_TRACK, UNSCORED_TRACK, find_scenario_files, read_scenario
from .errors import SceneError

PathLike = Union[str, Path]

#: the source's current step (steps 0-49 observed) and future length of Argoverse 2 scenarios
SOURCE_CURRENT_STEP, FUTURE_STEPS = 49, 60
#: the re-cut current steps written by default: 2, 3 and 4 s of history, and the source's own 5 s
DEFAULT_CURRENT_STEPS = (19, 29, 39, 49)


def recut_id(scenario_id: str, current_step: int) -> str:
    """The re-cut window's scenario id (and folder name)."""
    return f"{scenario_id}-c{current_step:02d}"


def recut_table(table, current_step: int, path: PathLike = "<table>"):
    """The av2 scenario table (pyarrow, the parquet file's every column) re-cut at ``current_step``
    (module docstring). Vectorized over rows; ``path`` names the source in errors."""
    import pyarrow as pa

    c = int(current_step)
    if not 0 <= c <= SOURCE_CURRENT_STEP:
        raise SceneError(path, f"current step {c} outside 0..{SOURCE_CURRENT_STEP} (a window needs "
                         f"{FUTURE_STEPS} future steps within the source's 110)")
    if table.num_rows == 0:
        raise SceneError(path, "scenario has no rows")
    num = int(table.column("num_timestamps")[0].as_py())
    if num < SOURCE_CURRENT_STEP + 1 + FUTURE_STEPS:
        raise SceneError(path, f"num_timestamps is {num}; a re-cut needs an Argoverse 2 scenario of "
                         f"{SOURCE_CURRENT_STEP + 1 + FUTURE_STEPS} steps")
    shift = c - SOURCE_CURRENT_STEP                                    # <= 0: source step = new step + shift
    step = table.column("timestep").to_numpy(zero_copy_only=False).astype(np.int64)
    new_step = step - shift
    keep = new_step < num
    track = table.column("track_id").to_numpy(zero_copy_only=False).astype(str)
    focal = str(table.column("focal_track_id")[0].as_py())

    # the new window's current step and future, per track: seen over all of them?
    names, inverse = np.unique(track, return_inverse=True)
    window = keep & (new_step >= SOURCE_CURRENT_STEP)
    seen = np.bincount(inverse[window], minlength=len(names))
    whole = seen == FUTURE_STEPS + 1                                   # the current step and 60 after it
    category = table.column("object_category").to_numpy(zero_copy_only=False).astype(np.int64)
    focal_whole = focal in names and bool(whole[np.searchsorted(names, focal)])
    if not focal_whole:
        raise SceneError(path, f"focal track {focal!r} is not seen at step {c} and the {FUTURE_STEPS} "
                         "steps after it; no window can be cut there")
    demote = (category == SCORED_TRACK) & ~whole[inverse]
    category = np.where(demote, UNSCORED_TRACK, category)
    category = np.where(track == focal, FOCAL_TRACK, category)

    rows = np.flatnonzero(keep)
    out = table.take(pa.array(rows))
    sid = recut_id(str(table.column("scenario_id")[0].as_py()), c)
    n = len(rows)
    replace = {
        "timestep": pa.array(new_step[rows], type=table.schema.field("timestep").type),
        "observed": pa.array(new_step[rows] <= SOURCE_CURRENT_STEP, type=pa.bool_()),
        "object_category": pa.array(category[rows], type=table.schema.field("object_category").type),
        "scenario_id": pa.array([sid] * n, type=table.schema.field("scenario_id").type),
    }
    if "start_timestamp" in table.column_names and "end_timestamp" in table.column_names:
        start = float(table.column("start_timestamp")[0].as_py())
        end = float(table.column("end_timestamp")[0].as_py())
        step_ns = (end - start) / (num - 1)
        for name, value in (("start_timestamp", start), ("end_timestamp", end)):
            kind = table.schema.field(name).type
            moved = value + shift * step_ns
            replace[name] = pa.array(np.full(n, moved), type=pa.float64()).cast(kind, safe=False)
    for name, column in replace.items():
        if name in out.column_names:
            out = out.set_column(out.column_names.index(name), name, column)
    return out


def recut_scenario(scenario_dir: PathLike, out_root: PathLike, current_steps=DEFAULT_CURRENT_STEPS,
                   overwrite: bool = False) -> List[Path]:
    """Write the scenario folder ``scenario_dir`` re-cut at each of ``current_steps`` under
    ``out_root`` (``<out_root>/<id>-c<step>/``, the av2 layout); returns the folders written. Each
    folder appears whole or not at all (written under a temporary name, then renamed); an existing
    one is an error unless ``overwrite``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    parquet, map_json = find_scenario_files(scenario_dir)
    read_scenario(parquet)              # every check the reader makes (nulls, steps, duplicates, NaN), named
    try:
        table = pq.read_table(parquet)
    except (pa.ArrowException, OSError) as exc:
        raise SceneError(parquet, f"cannot read parquet ({exc})") from None
    for name in ("track_id", "timestep", "object_category", "scenario_id", "focal_track_id", "num_timestamps"):
        if name not in table.column_names:
            raise SceneError(parquet, f"missing column {name!r}")
    out_root = Path(out_root)
    out_root.mkdir(parents=True, exist_ok=True)
    written = []
    for c in current_steps:
        cut = recut_table(table, c, parquet)
        sid = str(cut.column("scenario_id")[0].as_py())
        target = out_root / sid
        if target.exists() and not overwrite:
            raise SceneError(target, "exists already (pass overwrite to replace it)")
        tmp = out_root / f".{sid}.{os.getpid()}.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        try:
            pq.write_table(cut, tmp / f"scenario_{sid}.parquet")
            shutil.copyfile(map_json, tmp / f"log_map_archive_{sid}.json")
            if target.exists():
                shutil.rmtree(target)
            os.replace(tmp, target)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp)
        written.append(target)
    return written
