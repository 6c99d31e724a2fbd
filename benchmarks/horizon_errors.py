"""How far off is the first-ranked mode a short time ahead? Mean displacement error (m) at
0.1, 0.3, 0.5, 1, 2, 3 and 6 s of a checkpoint's K = 1 forecast (the decoded ranking), beside
constant velocity's, over every agent observed at that future step.

    python benchmarks/horizon_errors.py --checkpoint runs/main/run/best.pt \\
        --roots data/sumo-v5:holdout ../shared/data/av2 ../shared/data/av2-more \\
        --out benchmarks/results/horizon_errors.json

A forecast should be near constant velocity's a tenth of a second ahead (an agent cannot change its
velocity much in 0.1 s): a gap there is a start offset of the trajectory parametrisation, not a
forecasting error, and every agent with a short future (a pedestrian seen for one more second) is
scored on it. ``--max-scenes`` bounds the scenes a root (default 160). ``ROOT:SPLIT`` reads a split;
a bare folder of scenario folders is read as it is.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Dict

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import checkpoint_loaders, machine, print_table, write_json  # noqa: E402

#: future steps (0.1 s each)
HORIZONS = (1, 3, 5, 10, 20, 30, 60)


@torch.no_grad()
def study(model, loader, max_scenes: int) -> Dict[str, Dict[str, float]]:
    from ffinet_pyg.baselines import ConstantVelocity
    from ffinet_pyg.model import decode

    sums = {h: [0, 0.0, 0.0] for h in HORIZONS}
    scenes = 0
    for batch in loader:
        if scenes >= max_scenes:
            break
        scenes += batch.num_graphs
        out = decode(model, model(batch).float())
        a = batch["agent"]
        top = out.traj[torch.arange(a.y.size(0)), out.logits.argmax(-1)]            # [N, T_p, 2]
        cv = ConstantVelocity(a.y.size(1))(batch).traj[:, 0]
        for h in HORIZONS:
            if h > a.y.size(1):
                continue
            m = a.y_mask[:, h - 1]
            s = sums[h]
            s[0] += int(m.sum())
            s[1] += float((top[m, h - 1] - a.y[m, h - 1]).norm(dim=-1).sum())
            s[2] += float((cv[m, h - 1] - a.y[m, h - 1]).norm(dim=-1).sum())
    return {f"{h / 10:.1f} s": {"agents": n, "model": e / max(n, 1), "constant velocity": c / max(n, 1)}
            for h, (n, e, c) in sums.items() if n}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", action="append", required=True, help="a best.pt (repeat for several runs)")
    ap.add_argument("--roots", nargs="+", required=True, help="ROOT:SPLIT or a folder of scenario folders")
    ap.add_argument("--max-scenes", type=int, default=160)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    results = {}
    for ckpt, spec, model, loader in checkpoint_loaders(args.checkpoint, args.roots, batch_size=8):
        res = study(model, loader, args.max_scenes)
        results.setdefault(ckpt, {})[spec] = res
        print_table(f"{ckpt} on {spec}: mean displacement error (m) of the first-ranked mode",
                    ["ahead", "agents", "model", "constant velocity", "ratio"],
                    [[k, r["agents"], r["model"], r["constant velocity"],
                      r["model"] / max(r["constant velocity"], 1e-9)] for k, r in res.items()])
    if args.out:
        write_json(args.out, {"machine": machine(), "max_scenes": args.max_scenes, "results": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
