"""Small helpers shared by the benchmark scripts (timing, tables, JSON, machine)."""

from __future__ import annotations

import contextlib
import datetime
import json
import os
import platform
import importlib.util
import statistics
import sys
import time
from pathlib import Path
from typing import Callable, Dict, Iterator, List, Sequence, Tuple

REPO = Path(__file__).resolve().parents[1]
# this checkout's package, unless one is importable already (installed, or another checkout on
# PYTHONPATH: how train_throughput.py measures an older commit side by side)
if importlib.util.find_spec("ffinet_pyg") is None and str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def shared_sample() -> Path:
    """The shared real Argoverse 2 scenario folder (or exit with the reason)."""
    root = Path(os.environ.get("FFINET_SHARED", REPO.parent / "shared")) / "data" / "av2"
    found = sorted(p for p in root.glob("*") if p.is_dir()) if root.is_dir() else []
    if not found:
        sys.exit(f"the shared Argoverse 2 sample was not found under {root} (set FFINET_SHARED)")
    return found[0]


def timeit(fn: Callable[[], object], repeat: int = 20, warmup: int = 2) -> Dict[str, float]:
    """Median and min wall time of ``fn`` in milliseconds."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1e3)
    return {"median_ms": statistics.median(times), "min_ms": min(times), "repeat": repeat}


def machine() -> Dict[str, object]:
    import torch

    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError, StopIteration):   # /proc/cpuinfo is Linux only
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    # the instruction sets that decide float32 and bf16 speed: machines of the same name differ
    # (sessions of this project got Xeons with and without AMX, 1.5-2x apart in float32)
    features = {}
    caps = getattr(torch.cpu, "get_capabilities", None)
    with contextlib.suppress(Exception):
        have = caps() if caps else {}
        features = {k: bool(have[k]) for k in ("avx2", "avx512_f", "avx512_vnni", "avx512_bf16", "amx_bf16")
                    if k in have}
    mhz = None
    with contextlib.suppress(OSError, StopIteration, ValueError):
        with open("/proc/cpuinfo") as f:
            mhz = float(next(line.split(":", 1)[1] for line in f if line.startswith("cpu MHz")))
    return {"date": datetime.date.today().isoformat(), "cpu": cpu, "cores": os.cpu_count(), "cpu_mhz": mhz,
            "cpu_features": features, "python": platform.python_version(), "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(), "matmul_gflops": host_gflops()}


def host_gflops(n: int = 512, repeats: int = 20) -> float:
    """float32 GFLOP/s of an n x n matmul on torch's threads, best of three runs: machines of one
    name and even one machine from run to run differ (this project saw 15 % between two runs of the
    same job), so every figure carries the host speed it was measured at."""
    import torch

    a, b = torch.randn(n, n), torch.randn(n, n)
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(repeats):
            a @ b
        best = min(best, time.perf_counter() - start)
    return round(2 * n ** 3 * repeats / best / 1e9, 1)


def print_table(title: str, header: Sequence[str], rows: List[Sequence[object]]) -> None:
    cells = [[str(h) for h in header]] + [[f"{c:.3f}" if isinstance(c, float) else str(c) for c in r]
                                          for r in rows]
    width = [max(len(r[i]) for r in cells) for i in range(len(header))]
    print(f"\n{title}")
    for k, r in enumerate(cells):
        print("  " + "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, width))))
        if k == 0:
            print("  " + "  ".join("-" * w for w in width))


def write_json(path: str, payload: Dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2) + "\n")
    os.replace(tmp, path)
    print(f"\nwrote {path}")


def checkpoint_loaders(checkpoints: Sequence[str], roots: Sequence[str],
                       batch_size: int) -> Iterator[Tuple[str, str, object, object]]:
    """``(checkpoint, root spec, model in eval mode, DataLoader)`` for every checkpoint on every root,
    on CPU. A spec is ``ROOT:SPLIT``, or a folder read as :func:`ffinet_pyg.evaluate.resolve_split`
    reads it; each checkpoint's graphs are built with its own config."""
    import torch
    from torch_geometric.loader import DataLoader

    from ffinet_pyg.data import AV2Dataset
    from ffinet_pyg.evaluate import model_from_checkpoint, resolve_split

    for ckpt in checkpoints:
        model, cfg, _ = model_from_checkpoint(ckpt, torch.device("cpu"))
        model.eval()
        for spec in roots:
            root, _, split = spec.partition(":")
            root, split = (root, split) if split else resolve_split(root, "val")
            ds = AV2Dataset(root, split, config=cfg, workers=1, progress=False)
            yield ckpt, spec, model, DataLoader(ds, batch_size=batch_size)
