"""What the lane-path anchor costs a training step, walked in every step or kept with the graphs.

    python benchmarks/anchor_cost.py --data-root data/sumo-v5 --out benchmarks/results/anchor_cost.json
        [--split train] [--batches 12] [--batch-size 16]

For the main job's CPU preset (``ffinet_pyg.main.CPU_PRESET``) and Table V's baseline (the same
without current fusion, future feedback and global fusion), one process times training steps
(forward, loss, backward, Adam) on the same batches of kept graphs two ways, alternating batch by
batch so that the host's drifting speed hits both alike:

* **walked**: the batch without its kept anchors, so the model walks the lane paths itself (what
  every step did before graphs kept their anchors, and what a step on graphs read from disk does);
* **kept**: the anchors the graphs were built with (``data.dataset.attach_lane_anchors``).

It also times the walk alone on each batch, and how long attaching the anchors takes a scene
(once, on batches of 64 scenes, as ``train`` does for kept graphs before its first epoch).
Medians over ``--batches`` batches after one warm-up batch each.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, print_table, write_json  # noqa: E402

BASELINE = dict(current_fusion="none", use_feedback=False, use_future_interaction=False, use_feedforward=False,
                use_global_fusion=False)


def main(argv=None) -> int:
    from ffinet_pyg.main import DEFAULT_DATA   # the main job's data, named by the generator version

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-root", default=str(DEFAULT_DATA), help=f"default: the main job's data, {DEFAULT_DATA} (the JSON: version 5's)")
    ap.add_argument("--split", default="train")
    ap.add_argument("--batches", type=int, default=12)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    from torch_geometric.loader import DataLoader

    from ffinet_pyg import FFINet, FFINetConfig, FFINetLoss
    from ffinet_pyg.data import AV2Dataset
    from ffinet_pyg.data.dataset import attach_lane_anchors
    from ffinet_pyg.main import CPU_PRESET
    from ffinet_pyg.modules.predictor import anchor_windows, lane_path_anchor
    from ffinet_pyg.train import make_optimizer

    torch.manual_seed(0)
    cfg = dataclasses.replace(FFINetConfig(), **CPU_PRESET)
    ds = AV2Dataset(args.data_root, args.split, config=cfg, progress=False)
    n = (args.batches + 1) * args.batch_size
    graphs = [ds[i] for i in range(min(n, len(ds)))]
    start = time.perf_counter()
    attach_lane_anchors(graphs, cfg)
    attach_ms = 1000 * (time.perf_counter() - start) / len(graphs)
    batches = list(DataLoader(graphs, batch_size=args.batch_size))
    rows, results = [], {"attach_ms_per_scene": attach_ms}
    for name, extra in (("CPU preset (full)", {}), ("Table V baseline", BASELINE)):
        mcfg = dataclasses.replace(cfg, **extra)
        model = FFINet(mcfg).train()
        loss_fn, opt = FFINetLoss(mcfg), make_optimizer(model, mcfg)
        times = {"walked": [], "kept": [], "walk alone": []}

        def step(batch):
            t = time.perf_counter()
            loss = loss_fn(model(batch), batch)["total"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            return time.perf_counter() - t

        for i, batch in enumerate(batches):
            bare = batch.clone()
            del bare["agent"].lane_anchor
            t = time.perf_counter()
            lane_path_anchor(bare, mcfg.num_future_steps, mcfg.num_modes, mcfg.lane_dilations,
                             anchor_windows(bare["agent"], mcfg), mcfg.off_lane_types)
            walk = time.perf_counter() - t
            order = (("walked", bare), ("kept", batch)) if i % 2 == 0 else (("kept", batch), ("walked", bare))
            got = {k: step(b) for k, b in order}
            if i == 0:
                continue                                            # warm-up
            times["walk alone"].append(walk)
            for k, v in got.items():
                times[k].append(v)
        med = {k: statistics.median(v) for k, v in times.items()}
        results[name] = {"median_s": med, "batches": len(times["kept"]), "batch_size": args.batch_size,
                         "parameters": sum(p.numel() for p in model.parameters())}
        rows.append([name, med["walked"], med["kept"], med["walk alone"], f"{med['walked'] / med['kept']:.2f}x"])
    print_table(f"Training step, {args.batch_size} scenes a batch, median of {args.batches} "
                f"(attaching the anchors: {attach_ms:.1f} ms a scene, once)",
                ["model", "walked (s)", "kept (s)", "walk alone (s)", "speed-up"], rows)
    if args.out:
        write_json(args.out, {"machine": machine(), "results": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
