"""Training throughput and forward latency on the default (SUMO) scenes, where a step's time goes,
and what the scene cache costs on disk.

    python benchmarks/train_throughput.py --out benchmarks/results/train_throughput.json
        [--data data/sumo-v8] [--split val] [--scenes 128] [--configs cpu paper] [--amp off bf16]
        [--workers 0 1] [--steps 8] [--batch-sizes 16 32 64]

For each config (``cpu``: the main job's preset of the checkout measured, ``ffinet_pyg.main.CPU_PRESET``
(hidden 32, 5-point lanes, and in this version a narrower ActorNet); ``paper``: the
paper's model, FFINetConfig() as it is, at the same batch of 16 scenes so that it fits 24 GiB),
``--amp`` mode and number of DataLoader workers, a fresh process (so that its peak resident memory
is its own) trains on the first ``--scenes`` scenes of the split and reports:

* scenes/s over the timed steps (Adam as ``train`` makes it, fused where the checkout has
  ``train.make_optimizer``; the full loss), and the split of a step into *data*
  (waiting for the next batch: reading the cache, rebuilding the graph, batching), *forward*
  (model + loss) and *backward* (+ optimizer step);
* ``load ms/scene``: reading one cached scene and rebuilding its graph, in the main process;
* forward latency at batch 1 (eval, no grad), median over 10 scenes; with ``--amp bf16``, as
  evaluate and predict run it (``Precision.inference_model``: bf16 weights, no autocast) where the
  checkout has it, else under autocast;
* peak RSS, and the cache's bytes per scene.

``--batch-sizes`` trains the same configs at other batches (default: each config's own), to see
how far a larger batch fills the cores: on 2 cores the CPU preset's small layers leave the second
thread mostly idle at batch 16 (``docs/measurements.md``, "batch 32").

``--malloc keep`` (default) runs each child under the allocator setting the commands use
(glibc keeps freed memory: ``ffinet_pyg/runtime/memory.py``), ``--malloc system`` under malloc's defaults.

It only uses the package's public interfaces, so the same file measures another checkout:
``PYTHONPATH=/path/to/old/checkout python benchmarks/train_throughput.py ...`` (how before / after
figures are taken, side by side on one quiet machine).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import machine, print_table, write_json

import torch  # noqa: E402

import ffinet_pyg  # noqa: E402
from ffinet_pyg import FFINet, FFINetConfig, FFINetLoss  # noqa: E402
from ffinet_pyg.data import AV2Dataset, load_scene  # noqa: E402
from ffinet_pyg.runtime import Distributed, make_loader  # noqa: E402

def _cpu_preset() -> dict:
    """The main job's preset of the checkout measured (its model and batch; not its epochs)."""
    from ffinet_pyg.main import CPU_PRESET
    return {k: v for k, v in CPU_PRESET.items() if k not in ("epochs", "lr_decay_epoch")}


CONFIGS = {
    "cpu": _cpu_preset(),                                      # the main job's preset (ffinet_pyg.main)
    "paper": dict(batch_size=16),                              # FFINetConfig() itself, batch 16
}


def prepare_root(data: Path, split: str, scenes: int) -> Path:
    """A root whose ``split`` links the first ``scenes`` scenario folders of ``data/split``."""
    src = sorted(p for p in (data / split).iterdir() if p.is_dir())[:scenes]
    if not src:
        raise SystemExit(f"no scenario folders in {data / split} (generate the default data: python -m ffinet_pyg.main)")
    root = Path(tempfile.mkdtemp(prefix="ffinet-throughput-"))
    (root / split).mkdir()
    for p in src:
        (root / split / p.name).symlink_to(p.resolve())
    return root


def keep_freed_memory() -> None:
    """The allocator setting of ``ffinet_pyg.runtime.keep_freed_memory``, set directly (glibc)."""
    import ctypes

    libc = ctypes.CDLL("libc.so.6")
    libc.mallopt(-4, 0)              # M_MMAP_MAX: no mmap for large blocks
    libc.mallopt(-1, 2 ** 31 - 1)    # M_TRIM_THRESHOLD: never give the heap top back


def one_run(root: Path, cache: Path, split: str, name: str, amp: str, workers: int, steps: int,
            batch_size: int = 0) -> dict:
    import contextlib

    torch.manual_seed(0)
    cfg = FFINetConfig(**{**CONFIGS[name], **({"batch_size": batch_size} if batch_size else {})})
    ds = AV2Dataset(root, split, cfg, cache_root=cache, progress=False)
    files = sorted(Path(ds.cache_dir).glob("*.pt"))
    cache_bytes = sum(f.stat().st_size for f in files) / max(1, len(files))
    load_ms = []
    for f in files[:32]:
        t = time.perf_counter()
        load_scene(f)
        load_ms.append(1e3 * (time.perf_counter() - t))

    if amp != "off":
        from ffinet_pyg.runtime import Precision
        precision = Precision(amp, torch.device("cpu"))
        autocast = precision.autocast
    else:
        autocast = contextlib.nullcontext
    model = FFINet(cfg)
    loss_fn = FFINetLoss(cfg)
    try:                                              # the optimizer train makes, where the checkout has it
        from ffinet_pyg.train import make_optimizer
        opt = make_optimizer(model, cfg)
    except ImportError:
        opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    loader = make_loader(ds, cfg.batch_size, True, 0, Distributed(), workers)
    times = {"data": 0.0, "forward": 0.0, "backward": 0.0}
    done, it = 0, iter(loader)
    for step in range(steps + 2):                     # two warm-up steps are not counted
        t0 = time.perf_counter()
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            batch = next(it)
        t1 = time.perf_counter()
        with autocast():
            out = model(batch)
        if amp != "off":
            out = out.float()
        loss = loss_fn(out, batch)["total"]
        t2 = time.perf_counter()
        opt.zero_grad()
        loss.backward()
        opt.step()
        t3 = time.perf_counter()
        if step >= 2:
            times["data"] += t1 - t0
            times["forward"] += t2 - t1
            times["backward"] += t3 - t2
            done += batch.num_graphs
    total = sum(times.values())

    model.eval()
    latency = []
    forward_context = lambda: autocast()        # noqa: E731
    if amp != "off" and hasattr(precision, "inference_model"):
        # what evaluate / predict run where the checkout has it: weights cast once, no autocast
        model = precision.inference_model(model)
        forward_context = lambda: precision.forward_context(model)   # noqa: E731
    with torch.no_grad():
        from torch_geometric.data import Batch
        for i in range(11):
            one = Batch.from_data_list([ds[i % len(ds)]])
            t = time.perf_counter()
            with forward_context():
                model(one)
            if i:                                      # the first call warms up
                latency.append(1e3 * (time.perf_counter() - t))
    return {"config": name, "amp": amp, "loader_workers": workers, "batch_size": cfg.batch_size,
            "timed_steps": steps, "scenes_per_s": done / total, "step_s": total / steps,
            "share": {k: v / total for k, v in times.items()},
            "load_ms_per_scene": statistics.median(load_ms),
            "latency_ms_batch1": statistics.median(latency),
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "cache_bytes_per_scene": cache_bytes, "scenes": len(ds), "parameters": model.num_parameters(),
            "torch_threads": torch.get_num_threads(), "package": str(Path(ffinet_pyg.__file__).parent)}


def main() -> None:
    from ffinet_pyg.main import DEFAULT_DATA   # the main job's data, named by the generator version

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="benchmarks/results/train_throughput.json")
    parser.add_argument("--data", default=str(DEFAULT_DATA), help=f"a generated data root (default: the main job's, {DEFAULT_DATA})")
    parser.add_argument("--split", default="val")
    parser.add_argument("--scenes", type=int, default=128)
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--amp", nargs="+", default=["off"], choices=["off", "bf16"])
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 1], help="DataLoader worker processes")
    parser.add_argument("--steps", type=int, default=8, help="timed training steps per run")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[0],
                        help="scenes a step (default 0: each config's own batch)")
    parser.add_argument("--label", default="", help="a name for this checkout in the table and the JSON")
    parser.add_argument("--malloc", choices=["keep", "system"], default="keep",
                        help="keep: glibc keeps freed memory (what train / evaluate / predict set, "
                             "ffinet_pyg.runtime.keep_freed_memory; applied here directly, so an old checkout "
                             "runs under it too); system: malloc's defaults")
    parser.add_argument("--single", nargs=6, default=None, help=argparse.SUPPRESS)   # root cache config amp workers batch
    args = parser.parse_args()
    if any(b < 0 for b in args.batch_sizes):
        parser.error("--batch-sizes: each must be positive (0: the config's own)")
    if args.single is not None:
        if args.malloc == "keep":
            keep_freed_memory()
        root, cache, name, amp, workers, batch = args.single
        print(json.dumps(one_run(Path(root), Path(cache), args.split, name, amp, int(workers), args.steps, int(batch))))
        return
    root = prepare_root(Path(args.data), args.split, args.scenes)
    cache = root / "cache"
    for name in args.configs:                          # preprocess once per config, outside the timing
        AV2Dataset(root, args.split, FFINetConfig(**CONFIGS[name]), cache_root=cache,
                   workers=os.cpu_count() or 1, progress=False)
    results = []
    for name in args.configs:
        for amp in args.amp:
            for workers in args.workers:
                for batch in args.batch_sizes:
                    res = subprocess.run([sys.executable, __file__, "--split", args.split, "--steps", str(args.steps),
                                          "--malloc", args.malloc,
                                          "--single", str(root), str(cache), name, amp, str(workers), str(batch)],
                                         capture_output=True, text=True)
                    if res.returncode != 0:
                        raise SystemExit(f"run {name}/{amp}/{workers}/{batch} failed:\n{res.stderr[-3000:]}")
                    results.append(json.loads(res.stdout.strip().splitlines()[-1]))
                    r = results[-1]
                    print(f"{name} amp={amp} workers={workers} batch={r['batch_size']}: {r['scenes_per_s']:.2f} scenes/s",
                          flush=True)
    rows = [[r["config"], r["amp"], r["loader_workers"], r["batch_size"], r["scenes_per_s"], f"{100 * r['share']['data']:.1f}%",
             f"{100 * r['share']['forward']:.1f}%", f"{100 * r['share']['backward']:.1f}%", r["load_ms_per_scene"],
             r["latency_ms_batch1"], r["peak_rss_mib"], r["cache_bytes_per_scene"] / 1e3] for r in results]
    print_table(f"Training on {args.scenes} scenes of {args.data}/{args.split}, {torch.get_num_threads()} "
                f"threads, malloc {args.malloc}{' (' + args.label + ')' if args.label else ''}",
                ["config", "amp", "workers", "batch", "scenes/s", "data", "forward", "backward+step", "load ms/scene",
                 "latency ms (batch 1)", "peak RSS MiB", "cache KB/scene"], rows)
    write_json(args.out, {"machine": machine(), "label": args.label, "malloc": args.malloc, "data": args.data,
                          "split": args.split,
                          "scenes": args.scenes, "results": results})


if __name__ == "__main__":
    main()
