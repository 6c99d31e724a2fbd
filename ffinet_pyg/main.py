"""The main job: ``python -m ffinet_pyg.main [ROOT]``.

With no ROOT it works on the embedded default data: SUMO-simulated traffic written as Argoverse 2
scenarios under ``data/sumo-v<N>``, N the generator version (:data:`DEFAULT_DATA`; generated on first
use: 3,000 training, 300 validation and 300 holdout scenarios, seed 0, a few minutes). It then preprocesses the scenes, trains FFINet with a
CPU-sized config for a bounded time (``--minutes``, default 14), keeps the checkpoint of best
validation brier-minFDE(6), and reports it on the **holdout** split, which nothing was selected or
tuned on, beside every non-learned baseline (constant velocity, lane following, six lane paths;
``ffinet_pyg.baselines``), with the per-group breakdown. ``--also-eval ROOT [ROOT ...]`` adds a table
per extra root (real Argoverse 2 scenes, say); ``--also-eval-windows ROOT [ROOT ...]`` one more, over those
real scenes re-cut at the current steps 19, 29, 39 and 49 (``ffinet_pyg.recut``: four windows a scene, in a
temporary folder). Everything goes into ``--out`` (default
``runs/main``): checkpoints, ``metrics.json`` (``split``: reported, ``selection_split``: selected on),
``metrics.txt`` (the tables), ``also_eval/*.json``, ``summary.json`` and figures under ``figures/``.
Every config field is a flag over the preset (``--trajectory-points 0``, ``--current-fusion none``,
...), as are ``--config FILE`` and ``--paper-faithful``, as for ``train``.

With ROOT (an Argoverse 2 download, or any folder in its layout with ``train`` and ``val``)
it trains on that instead and reports on ``holdout`` where ROOT has one (an Argoverse 2 download
has none: its ``test`` split has no futures, so the report falls back to ``val`` and says that it
is the selection split); ``--preset paper`` uses the paper's full configuration (the default when
a GPU is present).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import List, Optional

from .cli import nonnegative_int, positive_float, positive_int
from .data.errors import SceneError
from .data.recut import DEFAULT_CURRENT_STEPS, recut_scenario
from .runtime import UserError
from .sim.scenarios import GENERATOR_VERSION

#: CPU-sized model for the bounded main job: the paper's architecture, narrower (hidden 32, and
#: trajectory / future encoder pyramids of 16, 32, 32 channels instead of ActorNet's 32, 64, 128,
#: which were a third of a step at this width) and with coarser lane nodes (5 centerline points a
#: segment). The budget decides how many epochs run, 16 at most (12 until 2026-12-24: an AVX-512 host
#: trained 12 in 10.7 of its 14 minutes; 15 fixed epochs against 11, seeds 0-2, holdout minFDE(6) / (1)
#: 2.57 / 5.79 against 2.64 / 6.02, ``docs/measurements.md``), and the last that fits runs at
#: the decayed learning rate (the paper's step schedule, shortened; ``train --time-limit``). On a
#: 2-core AMD EPYC (AVX2) an epoch of the default data takes 1.1-1.7 minutes with its
#: validation at batch 32, by the hour, so 8-12 fit the 14-minute budget; a 2.0 GHz Xeon without AMX fits 3. The cap was 6
#: until 2026-12-18: 9 epochs against 6 over seeds 0-2 (one thread each, fixed epochs, the last
#: decayed) gave holdout minFDE(6) / (1) 2.49 / 5.48, 2.66 / 6.12 and 2.69 / 5.22 against 2.91 / 5.90,
#: 2.76 / 6.19 and 2.87 / 5.70 (``docs/measurements.md``). A variant with 3-point lane segments
#: and 2 L2L layers trains 1.5-1.8x faster, but was not better over three runs (pedestrians worse;
#: measured 2026-12-15, the figures are in git history). Batch 32 (16 until 2026-12-23): this
#: preset's layers are too small for torch's second thread at batch 16 (2 threads ran 1.2x one),
#: and batch 32 trains 1.4x the scenes a second on 2 cores in a quiet hour, so 11 epochs fit where 8 did. At that
#: equal time (fixed epochs, seeds 0-2) holdout minFDE(6) / (1) were 2.61 / 6.19 against 2.66 / 6.23,
#: and every real-scene figure but Austin's pedestrians gained (``docs/measurements.md``, "batch 32").
#: Where the budget fits fewer whole epochs than ``MIN_EPOCHS`` (a slow CPU), a batch of 32 takes two
#: optimiser steps of 16 (``short_run_batch_size``): there the steps, not the scenes a second, are
#: what is short (a 4-minute budget here, seeds 0-2: holdout minFDE(1) 7.75 against 8.60 m, 289-313
#: steps against 141-216; ``docs/measurements.md``, "a slow CPU at batch 32").
#: the main job trains at least this many epochs whatever the CPU: where whole epochs would not fit
#: its budget, each is a random subset of the training scenes (``train --min-epochs``)
MIN_EPOCHS = 3
CPU_PRESET = dict(hidden=32, lane_points=5, actor_channels=(16, 32, 32), batch_size=32,
                  short_run_batch_size=16, epochs=16, lr_decay_epoch=15)
#: versioned with the generator (``sim.scenarios.GENERATOR_VERSION``): data of an older generator
#: under another name is left as it is, never mixed in or overwritten
DEFAULT_DATA = Path(f"data/sumo-v{GENERATOR_VERSION}")
DEFAULT_COUNTS = {"train": 3000, "val": 300, "holdout": 300}
#: the checkpoint is selected on this split (``train`` does it every epoch) ...
SELECTION_SPLIT = "val"
#: ... and reported on this one, where the data has it
REPORT_SPLIT = "holdout"
#: metrics reported as FFINet / the strongest baseline of each metric after the main job.
RATIO_KEYS = ("minFDE_k6", "brier_minFDE_k6", "minFDE_k1", "avgMinFDE", "avgMinADE", "actorCR")


def main_job_loader_workers() -> str:
    """DataLoader workers for the main job on CPU: none. ``train`` keeps every scene graph in memory
    once built (``--keep-in-memory auto``), so from the second epoch on no graph is rebuilt, and a
    worker would only take a core from torch's two threads. Measured on 2 cores (AMD EPYC, AVX2,
    2026-12-17, 480 training scenes, 3 epochs, scenes/s by epoch): no worker, graphs kept 10.0, 13.5,
    12.4; one worker, graphs kept 10.6, 11.8, 10.9; one worker, rebuilt every epoch (the main job
    before) 10.6, 10.2, 10.9. With a GPU, ``train``'s own ``--workers auto`` applies."""
    import torch

    return "auto" if torch.cuda.is_available() else "0"


def ensure_default_data(root: Path, counts, seed: int, workers: int) -> None:
    have = {s: len([p for p in (root / s).iterdir() if p.is_dir()]) if (root / s).is_dir() else 0 for s in counts}
    if all(have[s] >= n for s, n in counts.items()):
        print(f"default data: {root} ({', '.join(f'{s} {have[s]}' for s in counts)} scenarios)")
        return
    from .sim import generate, report

    print(f"generating the default data into {root}: SUMO traffic as Argoverse 2 scenarios "
          f"({', '.join(f'{s} {n}' for s, n in counts.items())}), seed {seed}")
    summary = generate(root, counts, seed=seed, workers=workers)
    print(report(summary))


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ffinet_pyg.main", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", nargs="?", default=None, help=f"dataset root (default: generate {DEFAULT_DATA})")
    parser.add_argument("--out", default="runs/main")
    parser.add_argument("--minutes", type=positive_float, default=14.0, help="training time budget")
    parser.add_argument("--preset", choices=["cpu", "paper"], default=None)
    parser.add_argument("--train", type=nonnegative_int, default=DEFAULT_COUNTS["train"], help="default data: train scenarios")
    parser.add_argument("--val", type=nonnegative_int, default=DEFAULT_COUNTS["val"], help="default data: val scenarios")
    parser.add_argument("--holdout", type=nonnegative_int, default=DEFAULT_COUNTS["holdout"],
                        help="default data: holdout scenarios (the split reported; nothing is selected on it)")
    parser.add_argument("--also-eval", nargs="+", default=[], metavar="ROOT",
                        help="also evaluate the trained model and every baseline on these roots (a folder of "
                             "scenario folders, or a dataset root with a val split), one table each")
    parser.add_argument("--also-eval-windows", nargs="+", default=[], metavar="ROOT",
                        help="also evaluate on these real scenes re-cut at earlier current steps "
                             "(ffinet_pyg.recut; written to a temporary folder), one table for all of them")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1)
    parser.add_argument("--figures", type=nonnegative_int, default=4)
    parser.add_argument("--report-only", action="store_true",
                        help="train nothing: evaluate the run already in --out (its best.pt) again, with this "
                             "code's metrics and baselines, and rewrite its reports")
    from .cli import add_config_args

    add_config_args(parser, skip=("seed",))
    args = parser.parse_args(argv)

    import torch

    from . import evaluate, train, visualize
    from .config import FFINetConfig
    from .files import atomic_write_text

    from .runtime import check_output_dir

    start = time.perf_counter()
    try:
        check_output_dir(args.out)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for flag, extras in (("--also-eval", args.also_eval), ("--also-eval-windows", args.also_eval_windows)):
        for extra in extras:
            if not Path(extra).is_dir():
                print(f"error: {flag} {extra}: folder not found", file=sys.stderr)
                return 2
    from .recut import scenario_folders

    try:                                          # before training, so that a bad root costs nothing
        for extra in args.also_eval_windows:
            scenario_folders(Path(extra))
    except UserError as exc:
        print(f"error: --also-eval-windows {exc}", file=sys.stderr)
        return 2
    root = Path(args.root) if args.root else DEFAULT_DATA
    if args.root is None:
        try:
            ensure_default_data(root, {"train": args.train, "val": args.val, "holdout": args.holdout},
                                args.seed, args.workers)
        except RuntimeError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    elif not root.is_dir():
        print(f"error: data root {root} not found", file=sys.stderr)
        return 2
    preset = args.preset or ("paper" if torch.cuda.is_available() else "cpu")
    from .cli import config_from_args
    from .config import ConfigError

    cfg = FFINetConfig(seed=args.seed) if preset == "paper" else dataclasses.replace(
        FFINetConfig(seed=args.seed), **CPU_PRESET)
    try:
        cfg = config_from_args(args, base=cfg)          # --config FILE, --paper-faithful, --<field> VALUE
    except (ConfigError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_file = out / "preset.json"
    cfg.save(cfg_file)
    run = out / "run"
    if args.report_only and not (run / "best.pt").is_file():
        print(f"error: --report-only: no trained run in {run} (no best.pt); run the main job first", file=sys.stderr)
        return 2
    train_args = ["--data-root", str(root), "--out", str(run), "--config", str(cfg_file),
                  "--time-limit", str(args.minutes * 60), "--min-epochs", str(MIN_EPOCHS),
                  "--preprocess-workers", str(args.workers),
                  "--workers", main_job_loader_workers()]
    if (run / "last.pt").exists():
        train_args.append("--resume")
    if args.report_only:
        print(f"--report-only: evaluating the trained run {run} again")
    else:
        print(f"training FFINet ({preset} preset: hidden {cfg.hidden}, {cfg.epochs} epochs at most, "
              f"{args.minutes:g} min budget) -> {run}")
    code = 0 if args.report_only else train.main(train_args)
    if code != 0:
        return code
    report_split = REPORT_SPLIT if (root / REPORT_SPLIT).is_dir() else SELECTION_SPLIT
    if report_split == SELECTION_SPLIT:
        print(f"note: {root} has no {REPORT_SPLIT!r} split with futures: reporting on {SELECTION_SPLIT!r}, the split "
              "the checkpoint was selected on, so these figures are optimistic", file=sys.stderr)
    metrics_file = out / "metrics.json"
    code = evaluate.main(["--data-root", str(root), "--split", report_split, "--checkpoint", str(run / "best.pt"),
                          "--out", str(metrics_file), "--breakdown"])
    if code != 0:
        return code
    metrics = json.loads(metrics_file.read_text())
    metrics["selection_split"] = SELECTION_SPLIT
    atomic_write_text(json.dumps(metrics, indent=2, default=float) + "\n", metrics_file)
    from .baselines import BASELINE_TITLES
    from .evaluate import format_tables, strongest_baselines
    from .metrics import format_breakdown

    best = strongest_baselines(metrics["baselines"], RATIO_KEYS)
    ratios = {k: metrics[k] / v if v else float("nan") for k, (_, v) in best.items()}
    ratio_line = "FFINet / the strongest baseline of each metric: " + ", ".join(
        f"{k} {ratios[k]:.2f}x ({BASELINE_TITLES[best[k][0]]})" for k in ratios)
    rows = {"FFINet": metrics, **{BASELINE_TITLES[n]: m for n, m in metrics["baselines"].items()}}
    tables = (f"{root}/{report_split} (checkpoint selected on {SELECTION_SPLIT})\n\n" + format_tables(rows)
              + "\n\n" + ratio_line)
    if "breakdown" in metrics:
        tables += "\n\n" + format_breakdown(metrics["breakdown"])
    also = {}
    import tempfile

    with tempfile.TemporaryDirectory(prefix="ffinet-windows-") as tmp:
        extras = [(f"{i:02d}-{Path(e).resolve().name}", str(e), str(e)) for i, e in enumerate(args.also_eval)]
        if args.also_eval_windows:
            folder = Path(tmp) / "windows"
            try:
                write_real_windows(args.also_eval_windows, folder)
            except (SceneError, UserError, OSError) as exc:
                print(f"error: --also-eval-windows: {exc}", file=sys.stderr)
                return 2
            extras.append(("windows", str(folder), "real windows: " + ", ".join(args.also_eval_windows)
                           + f" re-cut at the current steps {', '.join(map(str, DEFAULT_CURRENT_STEPS))}"))
        for name, extra, title in extras:
            extra_file = out / "also_eval" / f"{name}.json"
            print(f"\nalso evaluating on {title}")
            code = evaluate.main(["--data-root", extra, "--checkpoint", str(run / "best.pt"),
                                  "--out", str(extra_file), "--breakdown"])
            if code != 0:
                return code
            m = json.loads(extra_file.read_text())
            also[title] = {"file": str(extra_file), "FFINet": {k: v for k, v in m.items() if not isinstance(v, dict)},
                           "baselines": m["baselines"]}
            extra_rows = {"FFINet": m, **{BASELINE_TITLES[n]: b for n, b in m["baselines"].items()}}
            tables += f"\n\n{title} ({m['scenes']} scenes)\n\n" + format_tables(extra_rows)
            if "breakdown" in m:
                tables += "\n\n" + format_breakdown(m["breakdown"])
    atomic_write_text(tables + "\n", out / "metrics.txt")
    if args.figures:                              # --figures 0: none drawn
        visualize.main(["--data-root", str(root), "--split", report_split, "--checkpoint", str(run / "best.pt"),
                        "--out", str(out / "figures"), "--num", str(args.figures)])
    cv = metrics["baselines"]["constant-velocity"]
    ratio = metrics["minFDE_k6"] / cv["minFDE_k6"]
    summary = {"data_root": str(root), "split": report_split, "selection_split": SELECTION_SPLIT,
               "preset": preset, "config": cfg.to_dict(),
               "minutes_total": (time.perf_counter() - start) / 60, "minFDE_k6_vs_constant_velocity": ratio,
               "vs_strongest_baseline": {k: {"ratio": ratios[k], "baseline": best[k][0]} for k in ratios},
               "metrics": {k: v for k, v in metrics.items() if not isinstance(v, dict)},
               "baselines": metrics["baselines"], "also_eval": also, "checkpoint": str(run / "best.pt")}
    atomic_write_text(json.dumps(summary, indent=2, default=float) + "\n", out / "summary.json")
    print("\n" + ratio_line)
    print(f"\nFFINet minFDE (K=6) on {report_split} is {ratios['minFDE_k6']:.2f} x the strongest baseline's "
          f"({BASELINE_TITLES[best['minFDE_k6'][0]]}), {ratio:.2f} x constant velocity's; actorCR "
          f"{metrics['actorCR']:.3f} vs {cv['actorCR']:.3f}")
    print(f"results in {out}/: metrics.txt (tables), metrics.json, summary.json, figures/, run/ (checkpoints, "
          f"logs) — {summary['minutes_total']:.1f} min in all")
    return 0


def write_real_windows(roots, folder: Path, steps=DEFAULT_CURRENT_STEPS, overwrite: bool = False) -> int:
    """Every real scenario under ``roots`` re-cut at ``steps`` into ``folder``
    (:func:`~ffinet_pyg.data.recut.recut_scenario`); returns the windows written."""
    from .recut import scenario_folders

    return sum(len(recut_scenario(scene, folder, steps, overwrite=overwrite))
               for root in roots for scene in scenario_folders(Path(root)))


if __name__ == "__main__":
    sys.exit(main())
