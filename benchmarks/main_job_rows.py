"""Rows of finished main-job runs side by side, as mean and spread over seeds: the paper's Table V
(full model against its baseline) at the main job's own scale.

Each run is a full main job (same data, preset and 14-minute budget), its model set by flags::

    python -m ffinet_pyg.main --out runs/tv-full-s1 --seed 1 --also-eval ../shared/data/av2 ../shared/data/av2-more
    python -m ffinet_pyg.main --out runs/tv-base-s1 --seed 1 --current-fusion none --use-global-fusion false \\
        --use-feedback false --use-future-interaction false --use-feedforward false --also-eval ...
    python benchmarks/main_job_rows.py --run "full FFINet=runs/main" --run "full FFINet=runs/tv-full-s1" \\
        --run "baseline=runs/tv-base-s0" --run "baseline=runs/tv-base-s1" --out benchmarks/results/table_v_main.json

(Table V's baseline: no current fusion, no future feedback, no global fusion.) The current table
(``docs/measurements.md``) fixes the epochs instead of the budget, so that both rows train as long
whatever the host's speed: ``python -m ffinet_pyg.main data/sumo-v10 --seed S --minutes 120 --epochs 11
--lr-decay-epoch 10 [baseline flags] --out runs/{v10,tvb10}-sS --also-eval ...``. Reads each run's
``metrics.json`` (the holdout split) and ``also_eval/*.json`` (real scenes and other roots; a root whose
name is the run's own ``holdout`` keeps its number, ``02-holdout``), and its epochs from
``run/metrics.csv``. ``--keep OLD.json`` carries the runs an earlier call recorded (their folders
may be gone) into the table, under their labels; a run folder given again replaces its old record,
and ``--drop DIR`` leaves one out (a run made before a fix, say)::

    python benchmarks/main_job_rows.py --keep benchmarks/results/table_v_main.json \
        --run "full FFINet=runs/tv-full-s2" --run "baseline=runs/tv-base-s2" --out benchmarks/results/table_v_main.json
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path
from typing import Dict, List

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, print_table, write_json  # noqa: E402

HOLDOUT = ("brier_minFDE_k6", "minFDE_k6", "minFDE_k1", "avgMinFDE", "roughness_k1")
REAL = ("minFDE_k6", "minFDE_k1")


def read_run(path: Path) -> Dict:
    m = json.loads((path / "metrics.json").read_text())
    row = {f"holdout {k}": m.get(k, float("nan")) for k in HOLDOUT}
    seen = {"holdout"}                  # the run's own split: an --also-eval root of that name keeps its number
    for f in sorted((path / "also_eval").glob("*.json")) if (path / "also_eval").is_dir() else []:
        r = json.loads(f.read_text())
        name = f.stem.split("-", 1)[1] if f.stem[:2].isdigit() else f.stem      # 01-av2-more -> av2-more
        if name in seen:
            name = f.stem                                                         # 02-holdout
        seen.add(name)
        for k in REAL:
            if k in r:
                row[f"{name} {k}"] = r[k]
    with open(path / "run" / "metrics.csv") as fh:
        epochs = list(csv.DictReader(fh))
    row["epochs"] = len(epochs)
    row["val minFDE_k6 by epoch"] = [round(float(e["val_minFDE_k6"]), 3) for e in epochs]
    row["seed"] = m.get("config", {}).get("seed")
    return row


def main(argv: List[str] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", action="append", default=[], help="LABEL=RUN_DIR (repeat; a label per row)")
    ap.add_argument("--keep", default=None, help="an earlier --out JSON whose runs join the table")
    ap.add_argument("--drop", action="append", default=[], help="a run folder of --keep to leave out (repeat)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    runs: Dict[str, List[Dict]] = {}
    given = {spec.partition("=")[2] for spec in args.run}
    if args.keep:
        try:
            old = json.loads(Path(args.keep).read_text())["rows"]
        except (OSError, ValueError, KeyError, TypeError) as e:
            print(f"error: --keep {args.keep}: not a table this script wrote ({e})", file=sys.stderr)
            return 2
        for label, row in old.items():
            for r in row["runs"]:
                if r["dir"] not in given and r["dir"] not in args.drop:
                    runs.setdefault(label, []).append(r)
    for spec in args.run:
        label, _, path = spec.partition("=")
        if not path or not (Path(path) / "metrics.json").is_file():
            print(f"error: --run {spec}: expected LABEL=RUN_DIR with RUN_DIR/metrics.json", file=sys.stderr)
            return 2
        runs.setdefault(label, []).append({"dir": path, **read_run(Path(path))})
    if not runs:
        print("error: no runs: give --run LABEL=RUN_DIR or --keep OLD.json", file=sys.stderr)
        return 2
    first = next(iter(runs.values()))[0]
    keys = [k for k in first if isinstance(first[k], float)]
    rows, summary = [], {}
    for label, rs in runs.items():
        stats = {}
        for k in keys:
            v = np.array([r[k] for r in rs if k in r])
            stats[k] = {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0, "n": len(v)}
        summary[label] = {"runs": rs, "mean": stats}
        rows.append([f"{label} ({len(rs)} seed{'s' if len(rs) > 1 else ''})"]
                    + [f"{stats[k]['mean']:.2f} +- {stats[k]['std']:.2f}" for k in keys])
    print_table("Main-job runs: mean +- std over seeds", ["row"] + keys, rows)
    if args.out:
        write_json(args.out, {"machine": machine(), "rows": summary})
    return 0


if __name__ == "__main__":
    sys.exit(main())
