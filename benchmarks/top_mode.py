"""Why the first-ranked mode wins or loses against constant velocity: bias, spread and calibration.

``python benchmarks/top_mode.py --checkpoint runs/main/run/best.pt --roots data/sumo-v5:holdout \\
    ../shared/data/av2 ../shared/data/av2-more [--out benchmarks/results/top_mode.json]``

For every agent with a full 6 s future, in its own frame (x along its heading), the endpoint
error of the model's first-ranked mode (the checkpoint's own ranking) split into

* **along-track bias**: mean of (predicted - true) x at 6 s: negative = the model expects the
  agent to go less far than it does (a stop or slow-down it does not make);
* **lateral |error|**: mean |predicted - true| y at 6 s (a turn or lane change it does not make, or misses);

beside constant velocity's, and the **calibration** of the scores: the mean probability given to
the first-ranked mode against how often it is the best of the six (top-1 accuracy). Groups:
focal, scored, moving vehicles (truth ends 2 m or more from where it stands), fast vehicles
(faster than 6 m/s at the current step, as constant velocity reads it), standing agents,
pedestrians. ``mode-0 FDE`` is the first mode's error whatever its score: with the lane-path
anchor (the default) that mode is a residual on the lane-following path. ``ROOT:SPLIT`` reads a split of a dataset root; a bare folder of scenario folders
is read as it is.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Dict, Optional

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, print_table, write_json  # noqa: E402


#: "fast vehicles": current speed above this (m/s)
FAST = 6.0


def groups(agent, speed: Optional[torch.Tensor] = None) -> Dict[str, torch.Tensor]:
    from ffinet_pyg.data.av2_reader import FOCAL_TRACK, OBJECT_TYPES, SCORED_TRACK

    full = agent.y_mask.all(1)
    moved = agent.y[:, -1].norm(dim=-1) >= 2.0
    vehicle = agent.object_type == OBJECT_TYPES.index("vehicle")
    out = {"focal": full & (agent.category == FOCAL_TRACK), "scored": full & (agent.category == SCORED_TRACK),
           "moving vehicles": full & vehicle & moved}
    if speed is not None:
        out["fast vehicles"] = full & vehicle & (speed > FAST)
    return {**out, "standing": full & ~moved, "pedestrians": full & (agent.object_type == OBJECT_TYPES.index("pedestrian"))}


@torch.no_grad()
def study(model, loader) -> Dict[str, Dict[str, float]]:
    from ffinet_pyg.baselines import ConstantVelocity
    from ffinet_pyg.model import decode

    cv = ConstantVelocity(model.config.num_future_steps)
    sums: Dict[str, Dict[str, float]] = {}
    for batch in loader:
        out = decode(model, model(batch).float())
        agent = batch["agent"]
        top = out.prob.argmax(-1)
        rows = torch.arange(out.traj.size(0))
        end = out.traj[rows, top, -1]                                   # [N, 2]
        fde_all = (out.traj[:, :, -1] - agent.y[:, None, -1]).norm(dim=-1)
        cv_end = cv(batch).traj[:, 0, -1]
        truth = agent.y[:, -1]
        speed = cv_end.norm(dim=-1) / (model.config.num_future_steps / 10.0)     # 10 Hz
        for name, mask in groups(agent, speed).items():
            if not mask.any():
                continue
            s = sums.setdefault(name, {"agents": 0, "model_fde": 0.0, "cv_fde": 0.0, "model_along": 0.0,
                                       "cv_along": 0.0, "model_lateral": 0.0, "cv_lateral": 0.0,
                                       "top_prob": 0.0, "top1": 0.0, "mode0_fde": 0.0})
            s["agents"] += int(mask.sum())
            s["model_fde"] += float((end - truth)[mask].norm(dim=-1).sum())
            s["cv_fde"] += float((cv_end - truth)[mask].norm(dim=-1).sum())
            s["model_along"] += float((end - truth)[mask, 0].sum())
            s["cv_along"] += float((cv_end - truth)[mask, 0].sum())
            s["model_lateral"] += float((end - truth)[mask, 1].abs().sum())
            s["cv_lateral"] += float((cv_end - truth)[mask, 1].abs().sum())
            s["top_prob"] += float(out.prob[rows, top][mask].sum())
            s["top1"] += float((fde_all.argmin(-1) == top)[mask].float().sum())
            s["mode0_fde"] += float(fde_all[mask, 0].sum())
    return {g: {"agents": s["agents"], **{k: v / s["agents"] for k, v in s.items() if k != "agents"}}
            for g, s in sums.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--roots", nargs="+", required=True, help="ROOT:SPLIT or a folder of scenario folders")
    ap.add_argument("--mode-ranking", default=None, choices=["probability", "min_risk"])
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    from torch_geometric.loader import DataLoader

    from ffinet_pyg.data import AV2Dataset
    from ffinet_pyg.evaluate import model_from_checkpoint, resolve_split

    model, cfg, _ = model_from_checkpoint(args.checkpoint, torch.device("cpu"), mode_ranking=args.mode_ranking)
    model.eval()
    results = {}
    for spec in args.roots:
        root, _, split = spec.partition(":")
        root, split = (root, split) if split else resolve_split(root, "val")
        ds = AV2Dataset(root, split, config=cfg, workers=1, progress=False)
        results[spec] = study(model, DataLoader(ds, batch_size=16))
        rows = [[g, r["agents"], r["model_fde"], r["cv_fde"], r["model_along"], r["cv_along"], r["model_lateral"],
                 r["cv_lateral"], r["top_prob"], r["top1"], r["mode0_fde"]] for g, r in results[spec].items()]
        print_table(f"{spec}: first-ranked mode at 6 s (agent frame; along < 0: short of the truth)",
                    ["group", "agents", "FDE(1)", "CV FDE", "along bias", "CV along", "lateral", "CV lateral",
                     "top prob", "top-1 acc", "mode-0 FDE"], rows)
    if args.out:
        write_json(args.out, {"machine": machine(), "checkpoint": args.checkpoint,
                              "mode_ranking": args.mode_ranking or cfg.mode_ranking, "results": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
