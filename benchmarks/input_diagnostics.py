"""What each block can see at initialisation: the paper's raw inputs against this package's defaults.

    python benchmarks/input_diagnostics.py --out benchmarks/results/input_diagnostics.json

On the shared real Argoverse 2 scene (``../shared/data/av2``), for an untrained model of the
paper-faithful config and of the default config (same seed), it measures:

1. **A2A own input.** Replace the A2A block's target feature of an agent by another agent's and
   report the relative change of that agent's output (median over agents with >= 20 a2a
   neighbours, and over agents alone). A block that ignores its target scores near 0.
2. **Current position code.** Relative change of :math:`\\mathbf{z}^p = \\operatorname{MLP}^1(\\mathbf{p})`
   when a point moves from 40 m to 80 m on the same bearing, and when its bearing turns 10
   degrees at 40 m.
3. **Score head inputs.** Variance of the :math:`\\operatorname{MLP}^4` endpoint half of the score
   input against the :math:`\\mathbf{g}_i` half, with the scene's true endpoints as the modes.
4. **Left / right lane links to oncoming lanes** (heading difference over 90 degrees) with and
   without LaneGCN's neighbour filter.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics

import torch
from common import print_table, shared_sample, write_json

from ffinet_pyg import FFINet, FFINetConfig  # noqa: E402
from ffinet_pyg.data import process_scene  # noqa: E402
from ffinet_pyg.data.graph import A2A, L2L, lane_relation_names  # noqa: E402
from ffinet_pyg.geometry import wrap_angle  # noqa: E402


def a2a_own_input(model: FFINet, data) -> dict:
    """Relative output change of the A2A block when an agent's own target feature is swapped."""
    torch.manual_seed(1)
    block = model.observation.a2a
    s = data[A2A]
    n = data["agent"].num_nodes
    x = torch.randn(n, model.config.hidden)
    deg = torch.bincount(s.edge_index[1], minlength=n) - 1          # neighbours besides itself
    with torch.no_grad():
        base = block((x, x), s.edge_index, rel_pos=s.rel_pos, rel_heading=s.rel_heading)
        changes = []
        for i in range(n):
            x_dst = x.clone()
            x_dst[i] = x[(i + 1) % n]
            out = block((x, x_dst), s.edge_index, rel_pos=s.rel_pos, rel_heading=s.rel_heading)
            changes.append(float((out[i] - base[i]).norm() / base[i].norm().clamp(min=1e-9)))
    crowded = [c for c, d in zip(changes, deg.tolist()) if d >= 20]
    alone = [c for c, d in zip(changes, deg.tolist()) if d == 0]
    return {"crowded_agents": len(crowded), "own_input_change_crowded": statistics.median(crowded) if crowded else None,
            "alone_agents": len(alone), "own_input_change_alone": statistics.median(alone) if alone else None}


def position_code(model: FFINet) -> dict:
    enc, scale = model.agent_position_encoder, model.config.position_scale
    bearing = torch.linspace(0, 2 * math.pi, 37)[:-1]
    unit = torch.stack([torch.cos(bearing), torch.sin(bearing)], -1)
    turned = torch.stack([torch.cos(bearing + math.radians(10)), torch.sin(bearing + math.radians(10))], -1)
    with torch.no_grad():
        z40, z80, z40t = (enc(p / scale) for p in (40 * unit, 80 * unit, 40 * turned))
    rel = lambda a, b: float(((a - b).norm(dim=-1) / b.norm(dim=-1)).median())  # noqa: E731
    return {"change_40m_to_80m": rel(z80, z40), "change_10deg_bearing": rel(z40t, z40)}


def score_inputs(model: FFINet, data) -> dict:
    """Variance of the two halves of the score head's input, the true endpoints as the modes."""
    a = data["agent"]
    keep = a.y_mask[:, -1]
    seen = {}
    def keep_input(module, inputs, output) -> None:
        seen["g"] = inputs[0]
    hook = model.predictor.register_forward_hook(keep_input)
    with torch.no_grad():
        model(data)
        end = a.y[keep, -1][:, None].expand(-1, model.config.num_modes, -1)
        e = model.predictor.endpoint(end / model.predictor.endpoint_scale)
    hook.remove()
    g = seen["g"][keep]
    return {"endpoint_half_var": float(e.var()), "g_half_var": float(g.var()), "ratio": float(e.var() / g.var())}


def oncoming_links(data, cfg: FFINetConfig) -> dict:
    names = lane_relation_names(cfg.lane_dilations)
    l2l, heading = data[L2L], data["lane"].heading
    out = {}
    for side in ("left", "right"):
        src, dst = l2l.edge_index[:, l2l.relation == names.index(side)]
        d = wrap_angle(heading[src] - heading[dst]).abs()
        out[side] = {"links": int(src.numel()), "oncoming": int((d > math.pi / 2).sum())}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="benchmarks/results/input_diagnostics.json")
    args = parser.parse_args()
    sample = shared_sample()
    configs = {"paper-faithful": FFINetConfig.paper_faithful(), "defaults": FFINetConfig()}
    results, rows = {}, []
    for name, cfg in configs.items():
        torch.manual_seed(0)
        model = FFINet(cfg).eval()
        data = process_scene(sample, cfg)
        unfiltered = process_scene(sample, dataclasses.replace(cfg, lane_neighbor_filter=False))
        r = {"a2a": a2a_own_input(model, data), "position": position_code(model),
             "score": score_inputs(model, data), "lanes": oncoming_links(data, cfg),
             "lanes_unfiltered": oncoming_links(unfiltered, cfg)}
        results[name] = r
        lanes = r["lanes"]
        rows.append([name, r["a2a"]["own_input_change_crowded"], r["a2a"]["own_input_change_alone"] or float("nan"),
                     r["position"]["change_40m_to_80m"], r["position"]["change_10deg_bearing"], r["score"]["ratio"],
                     f"{lanes['left']['oncoming'] + lanes['right']['oncoming']} of "
                     f"{lanes['left']['links'] + lanes['right']['links']}"])
    un = results["defaults"]["lanes_unfiltered"]
    print_table(f"At initialisation, on {sample.name} (A2A: median over agents with >= 20 neighbours / alone; "
                f"lane links without the filter: {un['left']['oncoming'] + un['right']['oncoming']} of "
                f"{un['left']['links'] + un['right']['links']} oncoming)",
                ["config", "A2A own-input change (crowded)", "(alone)", "z^p 40->80 m", "z^p 10 deg",
                 "score var endpoint/g", "oncoming left/right links"], rows)
    write_json(args.out, {"sample": str(sample), "results": results})


if __name__ == "__main__":
    main()
