"""Forecasts of young and older tracks, against constant velocity.

``python benchmarks/track_age.py --checkpoint main=runs/main/run/best.pt [--checkpoint NAME=PATH ...] \\
    --roots data/sumo-v7:holdout ../shared/data/av2 ../shared/data/av2-more \\
    [--out benchmarks/results/track_age.json]``

A track is **young** when its first observed history step vector is at most ``--young`` (15) steps
before the current step: it began at most 1.5 s ago, so the model sees little of it (and, on a
real tracker, its start-up transient). For every moving agent with a future (last observed step
vector over 0.3 m/s), grouped by object type (vehicle, pedestrian, other) and age, the table gives
the error of the first-ranked mode at the agent's last observed future step (FDE(1), the
checkpoint's own ranking), the best of the K modes there (minFDE(K)) and constant velocity's FDE,
each a mean over the group. ``ROOT:SPLIT`` reads a split of a dataset root; a bare folder of
scenario folders is read as it is. Every checkpoint builds the graphs with its own config.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Dict, List

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import checkpoint_loaders, machine, print_table, write_json  # noqa: E402

#: metres a step (0.3 m/s at 10 Hz): an agent whose last step vector is shorter stands
MOVING_STEP = 0.03


def groups(agent, young: int) -> Dict[str, torch.Tensor]:
    from ffinet_pyg.modules.predictor import track_age
    from ffinet_pyg.data.av2_reader import OBJECT_TYPES

    last = agent.x[:, -1] * agent.x_mask[:, -1:].to(agent.x.dtype)
    moving = agent.y_mask.any(1) & (last.norm(dim=-1) > MOVING_STEP)
    age = track_age(agent.x_mask)
    vehicle = agent.object_type == OBJECT_TYPES.index("vehicle")
    ped = agent.object_type == OBJECT_TYPES.index("pedestrian")
    out = {}
    for tname, t in (("vehicle", vehicle), ("pedestrian", ped), ("other", ~vehicle & ~ped)):
        out[f"{tname}, young"] = moving & t & (age <= young)
        out[f"{tname}, older"] = moving & t & (age > young)
    return out


@torch.no_grad()
def study(model, loader, young: int) -> Dict[str, Dict[str, float]]:
    from ffinet_pyg.baselines import ConstantVelocity
    from ffinet_pyg.model import decode

    cv = ConstantVelocity(model.config.num_future_steps)
    sums: Dict[str, Dict[str, float]] = {}
    for batch in loader:
        out = decode(model, model(batch).float())
        agent = batch["agent"]
        rows = torch.arange(agent.num_nodes)
        steps = torch.arange(agent.y.size(1))
        last = (agent.y_mask.long() * steps).argmax(1)                             # last observed future step
        truth = agent.y[rows, last]                                                 # [N, 2]
        err = (out.traj[rows, :, last] - truth[:, None]).norm(dim=-1)               # [N, K]
        top = out.logits.argmax(-1)
        cv_err = (cv(batch).traj[rows, 0, last] - truth).norm(dim=-1)
        for name, mask in groups(agent, young).items():
            s = sums.setdefault(name, {"agents": 0, "fde1": 0.0, "min_fde": 0.0, "cv_fde": 0.0})
            s["agents"] += int(mask.sum())
            s["fde1"] += float(err[rows, top][mask].sum())
            s["min_fde"] += float(err.min(-1).values[mask].sum())
            s["cv_fde"] += float(cv_err[mask].sum())
    return {g: {"agents": s["agents"], **{k: (v / s["agents"] if s["agents"] else None)
                                          for k, v in s.items() if k != "agents"}}
            for g, s in sums.items()}


def main(argv: List[str] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", action="append", required=True, metavar="NAME=PATH",
                    help="a checkpoint to study, named (repeat for several)")
    ap.add_argument("--roots", nargs="+", required=True, help="ROOT:SPLIT or a folder of scenario folders")
    ap.add_argument("--young", type=int, default=15, help="history steps a young track has at most (default 15)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    named = []
    for item in args.checkpoint:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            ap.error(f"--checkpoint wants NAME=PATH, got {item!r}")
        if not Path(path).is_file():
            ap.error(f"--checkpoint {name}: no file {path}")
        named.append((name, path))
    results: Dict[str, Dict[str, Dict]] = {}
    for name, path in named:
        for _, spec, model, loader in checkpoint_loaders([path], args.roots, batch_size=16):
            results.setdefault(spec, {})[name] = study(model, loader, args.young)
    for spec, by_ckpt in results.items():
        rows = []
        for group in next(iter(by_ckpt.values())):
            for name, r in by_ckpt.items():
                g = r[group]
                if g["agents"]:
                    rows.append([group, name, g["agents"], g["fde1"], g["min_fde"], g["cv_fde"],
                                 g["fde1"] / max(g["cv_fde"], 1e-9)])
        print_table(f"{spec}: moving agents, young (age <= {args.young} steps) and older, error at the last "
                    "observed future step (m)", ["group", "checkpoint", "agents", "FDE(1)", "minFDE(K)", "CV FDE",
                                                 "FDE(1) / CV"], rows)
    if args.out:
        write_json(args.out, {"machine": machine(), "checkpoints": dict(named), "young": args.young,
                              "results": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
