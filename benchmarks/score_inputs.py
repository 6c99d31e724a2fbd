"""Does the score head read the mode endpoints, or only the agent feature g?

    python benchmarks/score_inputs.py --checkpoint runs/main/run/best.pt --data-root data/sumo-v2 --split holdout \
        --out benchmarks/results/score_inputs.json

The score of mode k is ``MLP^3([MLP^4(endpoint_k), g_i])``. This runs a trained checkpoint twice
over the same scenes: as it is, and with the endpoint half of every score input taken from another
mode of the same agent (the modes rolled by one), so that each score sees the wrong endpoint while
g stays. If the endpoints inform the score, the scores change and top-1 accuracy (the most
probable mode is the best one) drops; if g drowns them, nothing changes. It also reports the
variance of each half of the score input at the score MLP's first layer, as the two halves'
contributions ``W_end e`` and ``W_g g``.
"""

from __future__ import annotations

import argparse
from contextlib import contextmanager

import torch
from common import machine, print_table, write_json

from ffinet_pyg.evaluate import model_from_checkpoint
from ffinet_pyg.metrics import ForecastMetrics, GroupBreakdown
from ffinet_pyg.runtime import Distributed, make_loader, open_split


@contextmanager
def rolled_endpoints(model):
    """Within the block, the endpoint embeddings reaching the score head are rolled by one mode."""
    handle = model.predictor.endpoint.register_forward_hook(lambda mod, inp, out: out.roll(1, dims=1))
    try:
        yield
    finally:
        handle.remove()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--data-root", required=True)
    parser.add_argument("--split", default="holdout")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    device = torch.device("cpu")
    model, cfg, _ = model_from_checkpoint(args.checkpoint, device)
    loader = make_loader(open_split(args.data_root, args.split, cfg), 16, False, 0, Distributed(), 0)
    runs = {name: (ForecastMetrics(), GroupBreakdown()) for name in ("as trained", "endpoints rolled")}
    halves = {"endpoint": [], "g": []}
    changed = []

    def capture(mod, inp, out):
        x = inp[0]
        h = mod.block.lin1                                  # MLP^3 = MLP^1 block, then Linear
        w_end, w_g = h.weight[:, :cfg.hidden], h.weight[:, cfg.hidden:]
        halves["endpoint"].append(float((x[..., :cfg.hidden] @ w_end.t()).var()))
        halves["g"].append(float((x[..., cfg.hidden:] @ w_g.t()).var()))
    with torch.no_grad():
        for batch in loader:
            handle = model.predictor.score.register_forward_hook(capture)
            plain = model(batch)
            handle.remove()
            with rolled_endpoints(model):
                rolled = model(batch)
            changed.append(float((rolled.logits - plain.logits).abs().mean() / plain.logits.std().clamp(min=1e-9)))
            for name, out in (("as trained", plain), ("endpoints rolled", rolled)):
                out = model.decode(out)
                runs[name][0].update(out.traj, out.prob, batch)
                runs[name][1].update(out.traj, out.prob, batch)
    rows, report = [], {}
    for name, (metrics, groups) in runs.items():
        m, g = metrics.compute(), groups.compute()
        report[name] = {"brier_minFDE_k6": m["brier_minFDE_k6"], "minFDE_k1": m["minFDE_k1"],
                        "top1_moving": g["moving"]["top1"], "top1_all": g["all"]["top1"]}
        r = report[name]
        rows.append([name, r["brier_minFDE_k6"], r["minFDE_k1"], r["top1_all"], r["top1_moving"]])
    ve, vg = sum(halves["endpoint"]) / len(halves["endpoint"]), sum(halves["g"]) / len(halves["g"])
    report["score_logit_change_over_std"] = sum(changed) / len(changed)
    report["first_layer_variance"] = {"endpoint_half": ve, "g_half": vg, "ratio_endpoint_over_g": ve / vg}
    print_table(f"Score head inputs: {args.checkpoint} on {args.data_root}/{args.split}",
                ["run", "brier-minFDE(6)", "minFDE(1)", "top-1 acc (all)", "top-1 acc (moving)"], rows)
    print(f"\nmean |score change| / score std when the endpoints are rolled: {report['score_logit_change_over_std']:.3f}")
    print(f"first score layer: variance of W_end e {ve:.4f}, of W_g g {vg:.4f} (ratio {ve / vg:.3f})")
    if args.out:
        write_json(args.out, {"machine": machine(), "args": vars(args), "report": report})


if __name__ == "__main__":
    main()
