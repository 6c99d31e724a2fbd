"""Fast vehicles before a junction: how often they brake, and how often the model expects them to.

``python benchmarks/junction_approach.py --checkpoint runs/main/run/best.pt --roots data/sumo-v8:holdout \\
    ../shared/data/av2 ../shared/data/av2-more [--out benchmarks/results/junction_approach.json]``

For every vehicle faster than 6 m/s with a full 6 s future (scored or not), as ``sim stats`` reads it
(:func:`ffinet_pyg.sim.futures.junction_approaches`): whether an intersection lane node lies 5-60 m
ahead of it, and whether it **brakes** (the path it drives in 6 s is under 0.7 of what its current
speed would cover). Beside the truth, the model's view: **p(slow)**, the probability its score head
gives the modes that brake by the same rule (their path length against the same speed), whether
the first-ranked mode is one of them, and the first-ranked mode's endpoint error against constant
velocity's. A score head that learnt the simulator's junctions gives p(slow) near the simulated
braking share; a real vehicle with a higher p(slow) than that shows an input the model reads as a
cue to brake. The reliability rows bin every fast vehicle of a root by p(slow) and give the share
that braked in each bin.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Dict, List

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, print_table, write_json  # noqa: E402

#: p(slow) bin edges of the reliability rows
BINS = (0.0, 0.1, 0.3, 0.5, 0.7, 1.0001)


@torch.no_grad()
def scene_rows(model, data) -> Dict[str, np.ndarray]:
    """Per fast vehicle of one scene graph: junction ahead, truth braking, p(slow), top-mode slow, FDEs."""
    from ffinet_pyg.baselines import ConstantVelocity
    from ffinet_pyg.model import decode
    from ffinet_pyg.sim.futures import BRAKE_SHARE, junction_approaches, path_length

    app = junction_approaches(data)
    if not len(app["index"]):
        return {}
    raw = model(data).float()
    ranked = decode(model, raw)           # the checkpoint's ranking picks the first mode; p(slow) is
    idx = torch.as_tensor(app["index"])   # the score head's own, before min-risk swaps two scores
    traj, prob = raw.traj[idx].double(), raw.prob[idx].double()                  # [A, K, T, 2], [A, K]
    horizon = traj.size(2) / 10.0                                                 # s (10 Hz)
    # a mode brakes by the rule the truth does: its path under BRAKE_SHARE of the speed's distance
    slow = torch.as_tensor(path_length(traj.numpy()) < BRAKE_SHARE * app["speed"][:, None] * horizon)
    top = ranked.prob[idx].argmax(-1)
    rows = torch.arange(len(idx))
    truth = data["agent"].y[idx, -1].double()
    cv_end = ConstantVelocity(model.config.num_future_steps)(data).traj[idx, 0, -1].double()
    return {"junction": app["junction"], "brakes": app["covered"] < BRAKE_SHARE,
            "p_slow": (prob * slow).sum(-1).numpy(), "top_slow": slow[rows, top].numpy(),
            "fde1": (traj[rows, top, -1] - truth).norm(dim=-1).numpy(),
            "cv_fde": (cv_end - truth).norm(dim=-1).numpy(), "speed": app["speed"]}


def summarise(rows: Dict[str, np.ndarray]) -> Dict:
    def group(m):
        n = int(m.sum())
        if not n:
            return {"n": 0}
        return {"n": n, "brake_share": float(rows["brakes"][m].mean()), "p_slow": float(rows["p_slow"][m].mean()),
                "top_slow_share": float(rows["top_slow"][m].mean()), "fde1": float(rows["fde1"][m].mean()),
                "cv_fde": float(rows["cv_fde"][m].mean())}

    j = rows["junction"].astype(bool)
    out = {"all": group(np.ones_like(j)), "junction_ahead": group(j), "no_junction_ahead": group(~j), "reliability": []}
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        m = (rows["p_slow"] >= lo) & (rows["p_slow"] < hi)
        out["reliability"].append({"bin": [lo, min(hi, 1.0)], **group(m)})
    return out


def study(model, dataset) -> Dict:
    per: List[Dict[str, np.ndarray]] = []
    for i in range(len(dataset)):
        r = scene_rows(model, dataset[i])
        if r:
            per.append(r)
    if not per:
        return {"all": {"n": 0}}
    return summarise({k: np.concatenate([r[k] for r in per]) for k in per[0]})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--roots", nargs="+", required=True, help="ROOT:SPLIT or a folder of scenario folders")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    from ffinet_pyg.data import AV2Dataset
    from ffinet_pyg.evaluate import model_from_checkpoint, resolve_split

    model, cfg, _ = model_from_checkpoint(args.checkpoint, torch.device("cpu"))
    model.eval()
    results = {}
    for spec in args.roots:
        root, _, split = spec.partition(":")
        root, split = (root, split) if split else resolve_split(root, "val")
        results[spec] = r = study(model, AV2Dataset(root, split, config=cfg, workers=1, progress=False))
        cell = lambda g, k, f="{:.2f}": "-" if not g.get("n") else f.format(g[k])  # noqa: E731
        table = [[name, g["n"], cell(g, "brake_share"), cell(g, "p_slow"), cell(g, "top_slow_share"),
                  cell(g, "fde1"), cell(g, "cv_fde")]
                 for name, g in [(k, r[k]) for k in ("all", "junction_ahead", "no_junction_ahead") if k in r]
                 + [(f"p(slow) {b['bin'][0]:.1f}-{b['bin'][1]:.1f}", b) for b in r.get("reliability", [])]]
        print_table(f"{spec}: vehicles faster than 6 m/s with a full future",
                    ["group", "vehicles", "brake share", "p(slow)", "top mode slow", "FDE(1)", "CV FDE"], table)
    if args.out:
        write_json(args.out, {"machine": machine(), "checkpoint": args.checkpoint, "results": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
