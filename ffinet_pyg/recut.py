"""Re-cut real Argoverse 2 scenarios at earlier current steps (more real windows to evaluate on).

    python -m ffinet_pyg.recut SRC [SRC ...] --out DIR [--current-steps 19 29 39 49] [--overwrite]

Each SRC is one scenario folder or a folder of them. Every scenario becomes one folder a current step,
``DIR/<id>-c<step>/`` in the av2 layout (``ffinet_pyg.data.recut`` says what changes: the window's
current step and future move back, every history is at most step + 1 steps long). DIR is then a root
like any other: ``python -m ffinet_pyg.evaluate --checkpoint CKPT --data-root DIR --breakdown``, or
``main --also-eval DIR``. Folders already there are an error unless ``--overwrite``; a folder is
written whole or not at all. Exit status 1 when any scenario failed (each named with its problem),
2 when nothing can be read or written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List, Optional

from .data.errors import SceneError
from .data.recut import DEFAULT_CURRENT_STEPS, SOURCE_CURRENT_STEP, recut_scenario
from .runtime import UserError, check_output_dir


def scenario_folders(source: Path) -> List[Path]:
    """``source`` itself where it holds a ``scenario_*.parquet``, else its sub-folders that do."""
    if not source.is_dir():
        raise UserError(f"{source}: folder not found")
    if next(source.glob("scenario_*.parquet"), None) is not None:
        return [source]
    found = sorted(p for p in source.iterdir() if p.is_dir() and next(p.glob("scenario_*.parquet"), None) is not None)
    if not found:
        raise UserError(f"{source}: neither a scenario folder (scenario_*.parquet) nor a folder of them")
    return found


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ffinet_pyg.recut", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sources", nargs="+", metavar="SRC", help="a scenario folder, or a folder of them")
    parser.add_argument("--out", required=True, help="folder the re-cut scenario folders go to")
    parser.add_argument("--current-steps", type=int, nargs="+", default=list(DEFAULT_CURRENT_STEPS),
                        metavar="C", help=f"current steps of the new windows, 0..{SOURCE_CURRENT_STEP} "
                        f"(default {' '.join(map(str, DEFAULT_CURRENT_STEPS))}; {SOURCE_CURRENT_STEP} is "
                        "the source's own window)")
    parser.add_argument("--overwrite", action="store_true", help="replace folders already in --out")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    bad = [c for c in args.current_steps if not 0 <= c <= SOURCE_CURRENT_STEP]
    if bad:
        parser.error(f"--current-steps {bad}: each must be within 0..{SOURCE_CURRENT_STEP}")
    steps = sorted(set(args.current_steps))
    try:
        out = check_output_dir(args.out)
        scenes = [f for s in args.sources for f in scenario_folders(Path(s))]
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from tqdm import tqdm

    written, failed = 0, []
    for folder in tqdm(scenes, desc="recut", unit="scene", disable=args.no_progress, dynamic_ncols=True):
        try:
            written += len(recut_scenario(folder, out, steps, overwrite=args.overwrite))
        except SceneError as exc:
            failed.append(str(exc))
        except OSError as exc:
            print(f"error: cannot write under {out}: {exc}", file=sys.stderr)
            return 2
    print(f"{written} windows from {len(scenes) - len(failed)} of {len(scenes)} scenarios "
          f"(current steps {', '.join(map(str, steps))}) in {out}")
    for line in failed:
        print(f"failed: {line}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
