"""Time of each non-learned baseline a scene, on batches as evaluate makes them.

    python benchmarks/baseline_cost.py --data-root data/sumo-v2 --split holdout --out benchmarks/results/baseline_cost.json
    python benchmarks/baseline_cost.py --data-root ../shared/data/av2-more

Loads the split once (the CPU preset's scene graphs, batches of 16), then times every baseline's
forward over all batches, a few times, on the threads torch has (``--threads``).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import torch
from common import machine, print_table, write_json

from ffinet_pyg.baselines import BASELINES, make_baseline
from ffinet_pyg.config import FFINetConfig
from ffinet_pyg.evaluate import resolve_split
from ffinet_pyg.main import CPU_PRESET
from ffinet_pyg.runtime import Distributed, make_loader, open_split


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data-root", required=True)
    parser.add_argument("--split", default="holdout")
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = dataclasses.replace(FFINetConfig(), **CPU_PRESET)
    root, split = resolve_split(args.data_root, args.split)
    ds = open_split(root, split, cfg, progress=False)
    batches = list(make_loader(ds, args.batch, False, 0, Distributed(), 0))
    scenes = sum(int(b.num_graphs) for b in batches)
    rows, report = [], {}
    with torch.no_grad():
        for name in BASELINES:
            model = make_baseline(name, cfg)
            for b in batches[:1]:
                model(b)                                   # warm-up
            best = float("inf")
            for _ in range(args.repeat):
                start = time.perf_counter()
                for b in batches:
                    model(b)
                best = min(best, time.perf_counter() - start)
            report[name] = {"ms_per_scene": 1e3 * best / scenes, "scenes": scenes}
            rows.append([name, scenes, 1e3 * best / scenes])
    print_table(f"Baselines on {root}/{split} (batches of {args.batch}, {torch.get_num_threads()} threads, best of "
                f"{args.repeat})", ["baseline", "scenes", "ms / scene"], rows)
    if args.out:
        write_json(args.out, {"machine": machine(), "args": vars(args), "baselines": report})


if __name__ == "__main__":
    main()
