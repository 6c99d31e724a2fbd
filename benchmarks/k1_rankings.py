"""Which of a checkpoint's K modes should be shown at K = 1? The first mode's endpoint error under
several rankings, beside the model's initial prediction and the best of the K (the oracle).

    python benchmarks/k1_rankings.py --checkpoint runs/main/run/best.pt \\
        --roots data/sumo-v5:val ../shared/data/av2 ../shared/data/av2-more --out benchmarks/results/k1_rankings.json

Rankings (each agent's K trajectories stay as they are; only the choice of the first changes):

* ``probability``: the most probable mode (the paper's decoding);
* ``min_risk``: the mode of least expected endpoint distance to the others under the predicted
  mixture (``modules/predictor.py``: :func:`rank_min_risk`, the package's default);
* ``nearest_initial``: the mode whose endpoint is nearest the endpoint of the model's initial
  prediction :math:`\\hat{\\mathbf{p}}^c_i` (future feedback's single trajectory, trained by regression);

and, not a ranking, ``initial``: the initial prediction itself, and ``oracle``: the best mode.
Groups: every agent with a full 6 s future, then ``top_mode.py``'s groups (focal, scored, moving
vehicles, standing, pedestrians). ``ROOT:SPLIT`` reads a split; a bare folder of scenario folders is
read as it is. Choose on a validation split, never on the split you report.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Dict

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import checkpoint_loaders, machine, print_table, write_json  # noqa: E402
from top_mode import groups  # noqa: E402

CHOICES = ("probability", "min_risk", "nearest_initial", "initial", "oracle")


@torch.no_grad()
def study(model, loader) -> Dict[str, Dict[str, float]]:
    from ffinet_pyg.modules.predictor import rank_min_risk

    sums: Dict[str, Dict[str, float]] = {}
    for batch in loader:
        out = model(batch).float()
        if out.init_traj is None:
            raise SystemExit("error: this checkpoint has no initial prediction (future feedback off)")
        a = batch["agent"]
        masks = {"all with a future": a.y_mask.all(1), **groups(a)}
        end = out.traj[:, :, -1]                                                # [N, K, 2]
        fde = (end - a.y[:, None, -1]).norm(dim=-1)                             # [N, K]
        rows = torch.arange(fde.size(0))
        pick = {"probability": out.logits.argmax(-1),
                "min_risk": rank_min_risk(out.traj, out.logits).argmax(-1),
                "nearest_initial": (end - out.init_traj[:, None, -1]).norm(dim=-1).argmin(-1),
                "oracle": fde.argmin(-1)}
        err = {k: fde[rows, v] for k, v in pick.items()}
        err["initial"] = (out.init_traj[:, -1] - a.y[:, -1]).norm(dim=-1)
        for g, m in masks.items():
            s = sums.setdefault(g, {"agents": 0, **{c: 0.0 for c in CHOICES}})
            s["agents"] += int(m.sum())
            for c in CHOICES:
                s[c] += float(err[c][m].sum())
    return {g: {"agents": s["agents"], **{c: s[c] / max(s["agents"], 1) for c in CHOICES}} for g, s in sums.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", action="append", required=True, help="a best.pt (repeat for several runs)")
    ap.add_argument("--roots", nargs="+", required=True, help="ROOT:SPLIT or a folder of scenario folders")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    results = {}
    for ckpt, spec, model, loader in checkpoint_loaders(args.checkpoint, args.roots, batch_size=16):
        res = study(model, loader)
        results.setdefault(ckpt, {})[spec] = res
        print_table(f"{ckpt} on {spec}: endpoint error (m) of the mode shown at K = 1",
                    ["group", "agents", *CHOICES], [[g, r["agents"], *(r[c] for c in CHOICES)] for g, r in res.items()])
    if args.out:
        write_json(args.out, {"machine": machine(), "results": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
