"""What the lane-path anchor is made of, measured without a model: (1) the speed it walks at, (2)
which agents match a lane.

    python benchmarks/anchor_inputs.py --roots data/sumo-v5:holdout data/sumo-v5:val \\
        ../shared/data/av2 ../shared/data/av2-more --out benchmarks/results/anchor_inputs.json

(1) **Speed.** The lane heuristics (``baselines.py``) walked at the mean of each agent's last W
observed step vectors (W = 1: the last step, what constant velocity uses; W = 10: the last second),
scored like the model: endpoint error at 6 s of lane following (mode 1 of lane paths) and of the best
of the six lane paths, and constant velocity at the same speed, over focal agents and every agent
with a full future. The anchor's ``anchor_window`` is this W. An agent that brakes or accelerates is
ahead of or behind a mean that lags by half the window.

(2) **Lane matches by object type.** How many agents of each type match a lane node (the first step
of every lane heuristic and of the anchor), with and without the config's ``off_lane_types``. A type
that matches lanes on real maps but not in the simulator gets anchors at test time that it never
had in training.

``ROOT:SPLIT`` reads a split; a bare folder of scenario folders is read as it is. ``--max-scenes``
bounds the scenes a root (default 300).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Dict, Iterator

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, print_table, write_json  # noqa: E402

WINDOWS = (1, 3, 5, 10)


def loader_for(spec: str, cfg, batch_size: int = 16):
    from torch_geometric.loader import DataLoader

    from ffinet_pyg.data import AV2Dataset
    from ffinet_pyg.evaluate import resolve_split

    root, _, split = spec.partition(":")
    root, split = (root, split) if split else resolve_split(root, "val")
    return DataLoader(AV2Dataset(root, split, config=cfg, workers=1, progress=False), batch_size=batch_size)


def scene_batches(loader, max_scenes: int) -> Iterator:
    """The loader's batches until ``max_scenes`` scenes have been read (the last batch may pass it)."""
    scenes = 0
    for batch in loader:
        if scenes >= max_scenes:
            return
        scenes += batch.num_graphs
        yield batch


@torch.no_grad()
def speed_study(cfg, loader, max_scenes: int) -> Dict[str, Dict[str, float]]:
    from ffinet_pyg.baselines import LanePaths
    from ffinet_pyg.data.av2_reader import FOCAL_TRACK, OBJECT_TYPES
    from ffinet_pyg.modules.predictor import constant_velocity_anchor

    paths = LanePaths(cfg.num_future_steps, cfg.lane_dilations, 6, cfg.off_lane_types)
    sums: Dict[str, list] = {}
    for batch in scene_batches(loader, max_scenes):
        a = batch["agent"]
        full = a.y_mask.all(1)
        ped = a.object_type == OBJECT_TYPES.index("pedestrian")
        groups = {"focal": full & (a.category == FOCAL_TRACK), "every agent": full,
                  "vehicles": full & (a.object_type == OBJECT_TYPES.index("vehicle")), "pedestrians": full & ped}
        t = float(cfg.num_future_steps)
        for w in WINDOWS:
            v = constant_velocity_anchor(a.x, a.x_mask, 1, w)[:, 0]                    # [N, 2] a step
            modes = paths.modes(batch, v)                                               # agent frame
            fde = (modes[:, :, -1] - a.y[:, None, -1]).norm(dim=-1)                     # [N, 6]
            errs = {"constant velocity": (t * v - a.y[:, -1]).norm(dim=-1),
                    "lane following": fde[:, 0], "lane paths (K=6)": fde.min(1).values}
            for g, m in groups.items():
                for name, e in errs.items():
                    s = sums.setdefault(f"{g}|{name}|{w}", [0, 0.0])
                    s[0] += int(m.sum())
                    s[1] += float(e[m].sum())
    out: Dict[str, Dict[str, float]] = {}
    for key, (n, e) in sums.items():
        g, name, w = key.split("|")
        out.setdefault(f"{g}: {name}", {"agents": n})[f"W={w}"] = e / max(n, 1)
    return out


@torch.no_grad()
def match_study(cfg, loader, max_scenes: int) -> Dict[str, Dict[str, int]]:
    from ffinet_pyg.baselines import LaneGraph
    from ffinet_pyg.data.av2_reader import OBJECT_TYPES

    out: Dict[str, Dict[str, int]] = {}
    for batch in scene_batches(loader, max_scenes):
        a = batch["agent"]
        matched = {}
        for label, types in (("matched", ()), ("matched with off_lane_types", cfg.off_lane_types)):
            ai = LaneGraph(batch, cfg.lane_dilations, types).match(a)[0]
            m = torch.zeros(a.num_nodes, dtype=torch.bool)
            m[ai] = True
            matched[label] = m
        for k, name in enumerate(OBJECT_TYPES):
            of = a.object_type == k
            if not bool(of.any()):
                continue
            row = out.setdefault(name, {"agents": 0, "matched": 0, "matched with off_lane_types": 0})
            row["agents"] += int(of.sum())
            for label, m in matched.items():
                row[label] += int((m & of).sum())
    return out


def main(argv=None) -> int:
    from ffinet_pyg.config import FFINetConfig

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--roots", nargs="+", required=True, help="ROOT:SPLIT or a folder of scenario folders")
    ap.add_argument("--max-scenes", type=int, default=300)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    cfg = FFINetConfig()
    results = {}
    for spec in args.roots:
        speed = speed_study(cfg, loader_for(spec, cfg), args.max_scenes)
        matches = match_study(cfg, loader_for(spec, cfg), args.max_scenes)
        results[spec] = {"speed": speed, "lane matches": matches}
        print_table(f"{spec}: endpoint error at 6 s (m), walked at the mean of the last W step vectors",
                    ["group: heuristic", "agents"] + [f"W={w}" for w in WINDOWS],
                    [[k, r["agents"]] + [r[f"W={w}"] for w in WINDOWS] for k, r in speed.items()])
        print_table(f"{spec}: agents that match a lane (off_lane_types = {list(cfg.off_lane_types)})",
                    ["object type", "agents", "matched", "matched with off_lane_types"],
                    [[k, r["agents"], r["matched"], r["matched with off_lane_types"]] for k, r in matches.items()])
    if args.out:
        write_json(args.out, {"machine": machine(), "max_scenes": args.max_scenes,
                              "off_lane_types": list(cfg.off_lane_types), "results": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
