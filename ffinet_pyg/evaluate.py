"""Evaluate a checkpoint (and the constant-velocity reference) with the Argoverse 2 metrics.

    python -m ffinet_pyg.evaluate --data-root ROOT --split val --checkpoint RUN/best.pt --out METRICS.json
    python -m ffinet_pyg.evaluate --data-root ROOT --split val --baseline constant-velocity --out CV.json

Prints single-agent (focal agent, K = 1 and K = 6) and multi-agent (scored agents as K joint
worlds) tables like the paper's Tables I-IV, with a constant-velocity row as reference, and
writes JSON: the metrics at the top level, the reference under ``"baseline"``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

import torch

from .baselines import ConstantVelocity
from .checkpoint import CheckpointError, config_differences, load_checkpoint, load_model_state
from .cli import add_config_args, config_from_args, given_config_fields, positive_int
from .config import DECODE_FIELDS, FFINetConfig
from .data.dataset import atomic_write_text
from .data.errors import SceneError
from .metrics import ForecastMetrics, GroupBreakdown, format_breakdown
from .model import FFINet
from .runtime import (Distributed, Precision, UserError, add_speed_args, add_workers_arg, check_output_file, split_coverage, add_threads_arg, configure_threads,
                      loader_workers, make_loader, maybe_compile, open_split, pick_device)


@torch.no_grad()
def evaluate_model(model: torch.nn.Module, loader, device: torch.device, progress: bool = False,
                   desc: str = "evaluate", breakdown: Optional[GroupBreakdown] = None,
                   precision: Optional[Precision] = None) -> Dict[str, float]:
    """Metrics of ``model`` over every batch of ``loader`` (and the per-group ``breakdown``, if given),
    its forward in ``precision``'s :meth:`~ffinet_pyg.runtime.Precision.forward_context` when given
    (autocast, or nothing for a model already cast to bf16); metrics are always float32."""
    import contextlib

    from tqdm import tqdm

    model.eval()
    metrics = ForecastMetrics()
    for batch in tqdm(loader, desc=desc, unit="batch", disable=not progress, dynamic_ncols=True, leave=False):
        batch = batch.to(device)
        with precision.forward_context(model) if precision is not None else contextlib.nullcontext():
            out = model(batch)
        out = out.float()
        metrics.update(out.traj, out.prob, batch)
        if breakdown is not None:
            breakdown.update(out.traj, out.prob, batch)
    return metrics.compute()


def model_from_checkpoint(path: str, device: torch.device, expected: Optional[FFINetConfig] = None,
                          fields=None, mode_ranking: Optional[str] = None):
    """(model, config, state) from a checkpoint; ``expected`` must agree on ``fields``, except
    the decoding fields (:data:`DECODE_FIELDS`), which it sets; so does ``mode_ranking``."""
    state = load_checkpoint(path, map_location=device)
    cfg = state["config"]
    if expected is not None:
        names = set(fields) if fields is not None else set(cfg.to_dict())
        decode = {k: getattr(expected, k) for k in names & set(DECODE_FIELDS)}
        cfg = dataclasses.replace(cfg, **decode) if decode else cfg
        diff = config_differences(cfg, expected, sorted(names - set(DECODE_FIELDS)))
        if diff:
            detail = ", ".join(f"{k}: checkpoint {a!r} vs given {b!r}" for k, (a, b) in sorted(diff.items()))
            raise CheckpointError(f"{path}: was trained with another config ({detail}); "
                                  "leave out --config / overrides to use the checkpoint's own")
    if mode_ranking is not None:
        cfg = dataclasses.replace(cfg, mode_ranking=mode_ranking)
    model = FFINet(cfg).to(device)
    load_model_state(model, state, path)
    model.eval()
    return model, cfg, state


SINGLE = [("brier_minFDE_k6", "b-minFDE(6)"), ("minFDE_k6", "minFDE(6)"), ("MR_k6", "MR(6)"),
          ("minADE_k6", "minADE(6)"), ("minFDE_k1", "minFDE(1)"), ("MR_k1", "MR(1)"), ("minADE_k1", "minADE(1)")]
MULTI = [("avgBrierMinFDE", "avgB-minFDE"), ("avgMinADE", "avgMinADE"), ("avgMinFDE", "avgMinFDE"),
         ("actorMR", "actorMR"), ("actorCR", "actorCR")]


def format_tables(rows: Dict[str, Dict[str, float]]) -> str:
    """The two tables, one row per method."""
    def table(title, cols):
        width = max(len(n) for n in rows) + 2
        head = "".join(f"{label:>13}" for _, label in cols)
        lines = [title, " " * width + head]
        for name, m in rows.items():
            lines.append(f"{name:<{width}}" + "".join(
                f"{m.get(k, math.nan):>13.3f}" for k, _ in cols))
        return "\n".join(lines)
    n = next(iter(rows.values()))
    return "\n\n".join([
        table(f"Single-agent (focal agent, {n.get('num_scenarios', 0)} scenarios)", SINGLE),
        table(f"Multi-agent (scored agents as joint worlds, {n.get('num_multi_agent_scenarios', 0)} scenarios)",
              MULTI)])


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ffinet_pyg.evaluate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data-root", required=True)
    parser.add_argument("--split", default="val")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="a checkpoint written by ffinet_pyg.train")
    src.add_argument("--baseline", choices=["constant-velocity"], help="evaluate a reference predictor only")
    parser.add_argument("--out", default=None, help="metrics JSON to write")
    parser.add_argument("--eval-batch-size", type=positive_int, default=16, help="scenes a forward pass")
    add_workers_arg(parser)
    parser.add_argument("--cache", default=None, help="scene cache root (default: see AV2Dataset)")
    parser.add_argument("--device", default=None, help="cpu, cuda, cuda:1, ... (default: CUDA when present)")
    parser.add_argument("--breakdown", action="store_true",
                        help="also print (and write) the metrics of every agent group: focal / scored / other, "
                             "moving / stopped, object type, with top-1 accuracy and the score-loss pair share")
    add_speed_args(parser)
    add_threads_arg(parser)
    add_config_args(parser)
    args = parser.parse_args(argv)
    try:
        device = pick_device(args.device)
        if args.out:
            check_output_file(args.out)
        fields = given_config_fields(args)
        given = config_from_args(args) if fields else None
        rows: Dict[str, Dict[str, float]] = {}
        start = time.perf_counter()
        precision = Precision(args.amp, device)
        if args.checkpoint:
            model, cfg, state = model_from_checkpoint(args.checkpoint, device, given, fields)
            model = maybe_compile(precision.inference_model(model), args.compile)
        else:
            model, cfg = None, given or FFINetConfig()
        workers = loader_workers(args.workers, device)
        ds = open_split(args.data_root, args.split, cfg, args.cache, workers=max(1, workers))
        loader = make_loader(ds, args.eval_batch_size, False, 0, Distributed(), workers)
        configure_threads(args.threads)
        groups: Dict[str, GroupBreakdown] = {}
        new_groups = lambda: GroupBreakdown(cfg.cls_threshold, cfg.cls_ignore) if args.breakdown else None  # noqa: E731
        if model is not None:
            groups["FFINet"] = new_groups()
            rows["FFINet"] = evaluate_model(model, loader, device, progress=True, desc="FFINet",
                                            breakdown=groups["FFINet"], precision=precision)
        groups["constant velocity"] = new_groups()
        rows["constant velocity"] = evaluate_model(ConstantVelocity(cfg.num_future_steps), loader, device,
                                                   desc="constant velocity", breakdown=groups["constant velocity"])
    except (UserError, CheckpointError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except SceneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    main_row = rows["FFINet"] if model is not None else rows["constant velocity"]
    if not main_row.get("num_scenarios"):
        print(f"error: nothing to score in {args.data_root}/{args.split}: no scenario has a focal agent with a "
              f"future ({split_coverage(ds)}); a test split has no futures: use ffinet_pyg.predict",
              file=sys.stderr)
        return 2
    print(format_tables(rows))
    breakdown = {name: g.compute() for name, g in groups.items()} if args.breakdown else None
    if breakdown is not None:
        print("\n" + format_breakdown(breakdown))
    print(f"\n{split_coverage(ds)} in {time.perf_counter() - start:.1f} s")
    if args.out:
        payload = dict(main_row)
        payload.update({"method": "FFINet" if model is not None else "constant-velocity",
                        "split": args.split, "data_root": str(args.data_root),
                        "checkpoint": args.checkpoint, "baseline": rows["constant velocity"],
                        "config": cfg.to_dict(), "scenes": len(ds), "scenes_failed": ds.failed})
        if breakdown is not None:
            payload["breakdown"] = breakdown
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(json.dumps(payload, indent=2, default=float) + "\n", args.out)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
