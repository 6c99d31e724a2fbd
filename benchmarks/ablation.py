"""Ablations of the paper's Tables V-VIII, and of this package's departures from the paper,
on SUMO-simulated data: mean +- std over seeds.

    python benchmarks/ablation.py --out benchmarks/results/ablation.json [--tables V VI VII VIII ext]
    python benchmarks/ablation.py --data data/sumo-v2 --train-scenes 1000 --epochs 3 --seeds 3 --tables V \
        --rows baseline "full FFINet" --out benchmarks/results/ablation_v.json

Every row is one config (overrides of the base config below), trained with the same data,
budget and seeds for a fixed number of epochs (no checkpoint selection: ``last.pt``), and evaluated
with the single- and multi-agent metrics on the ``holdout`` split where the data has one (else
``val``): simulated road networks the model never saw, beside every non-learned baseline. A config shared by several
tables (the full model, "w/o current fusion" = "fusion: none") is trained once per seed.

Tables: ``V`` components (baseline = no current fusion, no future feedback, no global fusion),
``VI`` data decomposition, ``VII`` current fusion variants, ``VIII`` future feedback parts,
``ext`` the paper-faithful model against this package's defaults (issue 8), one departure at a time.
``--data`` reuses a generated root (for example the main job's ``data/sumo-v2``) instead of generating one.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Dict

from common import machine, print_table, write_json

from ffinet_pyg import evaluate, train  # noqa: E402
from ffinet_pyg.config import PAPER_FAITHFUL, FFINetConfig  # noqa: E402
from ffinet_pyg.sim import generate  # noqa: E402

NO_FUTURE = dict(use_feedback=False, use_future_interaction=False, use_feedforward=False)
TABLES: Dict[str, Dict[str, dict]] = {
    "V": {
        "baseline": dict(current_fusion="none", use_global_fusion=False, **NO_FUTURE),
        "w/o current fusion": dict(current_fusion="none"),
        "w/o future feedback": dict(NO_FUTURE),
        "w/o global fusion": dict(use_global_fusion=False),
        "full FFINet": {},
    },
    "VI": {
        "w/o current position": dict(use_current_positions=False),
        "w/o relatives": dict(use_relative=False),
        "full FFINet": {},
    },
    "VII": {
        "fusion: none": dict(current_fusion="none"),
        "fusion: neighbors": dict(current_fusion="neighbors"),
        "fusion: nearest (full)": {},
    },
    "VIII": {
        "feedback": dict(use_future_interaction=False, use_feedforward=False),
        "feedback + future": dict(use_feedforward=False),
        "feedback + future + feedforward (full)": {},
    },
    "ext": {
        "paper-faithful": dict(PAPER_FAITHFUL),
        "defaults, raw metres": dict(position_scale=1.0, rel_pos_scale=1.0, endpoint_scale=1.0),
        "defaults, no residual": dict(interaction_residual=False),
        "defaults, plain LaneGCN": dict(lane_relative=False),
        "defaults, max-margin score": dict(cls_loss="max_margin"),
        "defaults + joint WTA (weight 1)": dict(joint_weight=1.0),
        "defaults (full FFINet)": {},
    },
}
SHOWN = ["brier_minFDE_k6", "minFDE_k6", "MR_k6", "minFDE_k1", "avgMinFDE", "actorMR", "actorCR"]


def run_key(overrides: dict) -> str:
    return json.dumps(overrides, sort_keys=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="benchmarks/results/ablation.json")
    parser.add_argument("--tables", nargs="+", default=list(TABLES), choices=list(TABLES))
    parser.add_argument("--rows", nargs="+", default=None,
                        help="only these rows of the chosen tables (names as printed), e.g. to fit a time budget")
    parser.add_argument("--data", default=None, help="simulated data root (default: generated in a temp folder)")
    parser.add_argument("--train", type=int, default=600, help="training scenarios generated (with no --data)")
    parser.add_argument("--val", type=int, default=150, help="held-out scenarios generated (with no --data)")
    parser.add_argument("--train-scenes", type=int, default=None,
                        help="train on the first N training scenes (by scenario id) of the data only")
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--hidden", type=int, default=32)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    if args.seeds < 1 or args.epochs < 1 or (args.train_scenes is not None and args.train_scenes < 1):
        parser.error("--seeds, --epochs and --train-scenes must be at least 1")
    start = time.perf_counter()
    data = Path(args.data) if args.data else Path(tempfile.mkdtemp(prefix="ffinet-ablation-"))
    if not args.data:
        generate(data, {"train": args.train, "holdout": args.val}, seed=1234, workers=args.workers, progress=False)
    report_split = "holdout" if (data / "holdout").is_dir() else "val"
    base = FFINetConfig(hidden=args.hidden, lane_points=5, batch_size=16, epochs=args.epochs,
                        lr_decay_epoch=max(1, round(0.8 * args.epochs)))
    runs = Path(tempfile.mkdtemp(prefix="ffinet-ablation-runs-"))
    tables = {t: {name: o for name, o in TABLES[t].items() if args.rows is None or name in args.rows}
              for t in args.tables}
    unknown = set(args.rows or ()) - {name for t in args.tables for name in TABLES[t]}
    if unknown:
        parser.error(f"no such rows in tables {args.tables}: {sorted(unknown)}")
    configs = {run_key(o): o for t in tables.values() for o in t.values()}
    results: Dict[str, list] = {key: [] for key in configs}
    baselines = None
    subset = ["--train-scenes", str(args.train_scenes)] if args.train_scenes else []
    for seed in range(args.seeds):
        for i, (key, overrides) in enumerate(configs.items()):
            cfg = dataclasses.replace(base, seed=seed, **overrides)
            tag = f"cfg{i}-s{seed}"
            cfg_file = runs / f"{tag}.json"
            cfg.save(cfg_file)
            code = train.main(["--data-root", str(data), "--out", str(runs / tag), "--config", str(cfg_file),
                               "--val-split", "none", "--no-progress", "--workers", "1"] + subset)
            if code != 0:
                raise SystemExit(f"training {tag} ({overrides}) failed ({code})")
            metrics_file = runs / f"{tag}-metrics.json"
            code = evaluate.main(["--data-root", str(data), "--split", report_split, "--checkpoint",
                                  str(runs / tag / "last.pt"), "--out", str(metrics_file), "--workers", "1"])
            if code != 0:
                raise SystemExit(f"evaluating {tag} failed ({code})")
            m = json.loads(metrics_file.read_text())
            baselines = m["baselines"]
            results[key].append(m)
            print(f"[{(time.perf_counter() - start) / 60:.1f} min] seed {seed} {overrides or 'full'}: "
                  f"b-minFDE(6) {m['brier_minFDE_k6']:.3f}, minFDE(6) {m['minFDE_k6']:.3f}", flush=True)

    def stats(key):
        out = {}
        for k in SHOWN:
            vals = [r[k] for r in results[key]]
            out[k] = {"mean": statistics.mean(vals), "std": statistics.stdev(vals) if len(vals) > 1 else 0.0,
                      "values": vals}
        return out
    report = {}
    for t in args.tables:
        rows, report[t] = [], {}
        for name, overrides in tables[t].items():
            s = stats(run_key(overrides))
            report[t][name] = {"overrides": overrides, "metrics": s}
            rows.append([name] + [f"{s[k]['mean']:.3f} ± {s[k]['std']:.3f}" for k in SHOWN])
        rows += [[name] + [f"{b[k]:.3f}" for k in SHOWN] for name, b in baselines.items()]
        print_table(f"Table {t} on SUMO data ({data}/{report_split}): hidden {args.hidden}, {args.epochs} epochs, "
                    f"{args.seeds} seeds (mean ± std)", ["row"] + SHOWN, rows)
    write_json(args.out, {"machine": machine(), "scale": vars(args), "data": str(data), "tables": report,
                          "report_split": report_split, "baselines": baselines,
                          "minutes": (time.perf_counter() - start) / 60})


if __name__ == "__main__":
    main()
