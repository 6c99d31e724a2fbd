"""Build the scene-graph cache of one split.

    python -m ffinet_pyg.preprocess ROOT --split SPLIT [--workers N] [--cache DIR]

Prints a summary (and every failed scene with its file and problem) and exits
with status 1 when any scene failed, 2 when the split cannot be read at all.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import List, Optional

from .cli import add_config_args, config_from_args, positive_int
from .data.dataset import PreprocessError, default_cache_root, load_scene, process_split
from .data.graph import lane_relation_names
from .runtime import UserError, check_output_dir


def describe_graph(data, cfg) -> str:
    """A few lines a person can read about one scene graph."""
    import torch

    agent, lane = data["agent"], data["lane"]
    lines = [f"scene {data.scenario_id} ({data.city}): {agent.num_nodes} agents, "
             f"{lane.num_nodes} lane nodes, origin {data.origin.view(-1).tolist()} (city frame)",
             f"  agents in the loss: {int(agent.loss_mask.sum())}, "
             f"focal: {int((agent.category == 3).sum())}, scored: {int((agent.category == 2).sum())}"]
    for et in data.edge_types:
        store = data[et]
        extra = ""
        if et[1] == "l2l":
            counts = torch.bincount(store.relation, minlength=len(lane_relation_names(cfg.lane_dilations)))
            extra = "  (" + ", ".join(f"{n} {c}" for n, c in zip(lane_relation_names(cfg.lane_dilations),
                                                              counts.tolist())) + ")"
        elif hasattr(store, "rel_pos") and store.num_edges:
            d = store.rel_pos.norm(dim=-1)
            extra = f"  (distance max {d.max():.1f} m)"
        lines.append(f"  {et[0]:>5} -{et[1]}-> {et[2]:<5} {store.num_edges:6d} edges{extra}")
    return "\n".join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ffinet_pyg.preprocess", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", help="dataset root holding <split>/<scenario_id>/ folders")
    parser.add_argument("--split", default="train")
    parser.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1)
    parser.add_argument("--cache", default=None, help="cache root (default <root>/processed, "
                        "or ~/.cache/ffinet_pyg/... where root is read-only)")
    parser.add_argument("--no-progress", action="store_true")
    add_config_args(parser)
    args = parser.parse_args(argv)
    try:
        cfg = config_from_args(args)
    except ValueError as exc:     # ConfigError included
        print(f"error: {exc}", file=sys.stderr)
        return 2

    raw = Path(args.root) / args.split
    if args.cache:
        try:
            check_output_dir(args.cache, "--cache")
        except UserError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    cache_root = Path(args.cache) if args.cache else default_cache_root(args.root)
    out = cache_root / f"{args.split}-{cfg.scene_key()}"
    try:
        summary = process_split(raw, out, cfg, workers=args.workers, progress=not args.no_progress)
    except (FileNotFoundError, PreprocessError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(summary.report())
    print(f"cache: {out}")
    first = sorted(out.glob("*.pt"))
    if first:
        print(describe_graph(load_scene(first[0]), cfg))
    return 0 if summary.ok else 1


if __name__ == "__main__":
    sys.exit(main())
