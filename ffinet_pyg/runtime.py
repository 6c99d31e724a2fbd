"""What the commands share: device choice, torchrun process groups, datasets and loaders, mixed
precision and compilation, CPU threads, and output-path checks."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import torch
import torch.distributed as dist
from torch.utils.data import DistributedSampler
from torch_geometric.loader import DataLoader

from .cli import workers_count
from .config import FFINetConfig
from .data.dataset import AV2Dataset, PreprocessError


class UserError(Exception):
    """A problem with what the user asked for; the command prints it and exits 2."""


def pick_device(name: Optional[str] = None, local_rank: int = 0) -> torch.device:
    """``name`` if given, else CUDA when present (this process's GPU under torchrun), else CPU.
    A device that does not exist here is a :class:`UserError` (before any file is read)."""
    if name:
        try:
            device = torch.device(name)
        except (RuntimeError, ValueError):
            raise UserError(f"--device {name!r} is not a device name (cpu, cuda, cuda:1, mps, ...)") from None
        if device.type == "cuda":
            if not torch.cuda.is_available():
                why = "torch was built without CUDA" if torch.version.cuda is None else "no CUDA GPU is visible"
                raise UserError(f"--device {name}: CUDA is not available on this machine ({why}; torch "
                                f"{torch.__version__})")
            if device.index is not None and device.index >= torch.cuda.device_count():
                raise UserError(f"--device {name}: this machine has {torch.cuda.device_count()} CUDA device(s)")
        elif device.type == "mps" and not torch.backends.mps.is_available():
            raise UserError(f"--device {name}: MPS is not available on this machine")
        elif device.type not in ("cpu", "cuda", "mps"):
            raise UserError(f"--device {name}: only cpu, cuda and mps are supported")
        return device
    if torch.cuda.is_available():
        return torch.device("cuda", local_rank % torch.cuda.device_count())
    return torch.device("cpu")


@dataclass
class Distributed:
    """This process's place in a torchrun job (a single process is rank 0 of 1)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls) -> "Distributed":
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls()
        return cls(int(os.environ["RANK"]), world, int(os.environ.get("LOCAL_RANK", "0")))

    def init(self, device: torch.device) -> None:
        if self.enabled and not dist.is_initialized():
            backend = "nccl" if device.type == "cuda" else "gloo"
            if device.type == "cuda":
                torch.cuda.set_device(device)
            dist.init_process_group(backend, rank=self.rank, world_size=self.world_size)

    def barrier(self) -> None:
        if self.enabled:
            dist.barrier()

    def all_sum(self, t: torch.Tensor) -> torch.Tensor:
        if self.enabled:
            t = t.clone()
            dist.all_reduce(t)
        return t

    def close(self) -> None:
        if self.enabled and dist.is_initialized():
            dist.destroy_process_group()


def open_split(root: str, split: str, cfg: FFINetConfig, cache: Optional[str] = None, workers: int = 1,
               progress: bool = True) -> AV2Dataset:
    """The dataset of one split, with errors a person can act on."""
    if not Path(root).is_dir():
        raise UserError(f"data root {root} not found")
    if cache is not None:
        check_output_dir(cache, "--cache")
    if not (Path(root) / split).is_dir():
        have = sorted(p.name for p in Path(root).iterdir() if p.is_dir() and p.name != "processed")
        raise UserError(f"split {split!r} not found under {root} (found: {', '.join(have) or 'nothing'})")
    try:
        ds = AV2Dataset(root, split, config=cfg, cache_root=cache, workers=workers, progress=progress)
    except (FileNotFoundError, PreprocessError) as exc:
        raise UserError(str(exc)) from None
    if len(ds) == 0:
        failed = ds.failed
        raise UserError(f"split {split!r} under {root} has no usable scene"
                        + (f" ({len(failed)} failed to preprocess, e.g. {next(iter(failed.values()))})"
                           if failed else ""))
    return ds


def split_coverage(ds: AV2Dataset) -> str:
    """``"N of M scenes of ROOT/SPLIT"``, with the failed ones named: what a result covers."""
    failed = ds.failed
    total = len(ds) + len(failed)
    text = f"{len(ds)} of {total} scenes of {ds.raw_split_dir}"
    if failed:
        sid, why = next(iter(sorted(failed.items())))
        text += (f" ({len(failed)} failed preprocessing and are not in this result, e.g. {why}; "
                 f"all listed in {ds.cache_dir / 'index.json'})")
    return text


def make_loader(ds, batch_size: int, shuffle: bool, seed: int, dist_info: Distributed,
                workers: int = 0) -> DataLoader:
    """A loader whose global batch is ``batch_size`` whatever the number of processes.

    Every process (one alone included) draws from a :class:`DistributedSampler` with the same
    seed, so a torchrun job sees exactly the batches of a single-process run, split between
    its processes. ``batch_size`` must divide by the number of processes.
    """
    if batch_size % dist_info.world_size:
        raise UserError(f"batch size {batch_size} does not divide among {dist_info.world_size} processes")
    sampler = DistributedSampler(ds, num_replicas=dist_info.world_size, rank=dist_info.rank, shuffle=shuffle,
                                 seed=seed, drop_last=False)
    return DataLoader(ds, batch_size=batch_size // dist_info.world_size, sampler=sampler, num_workers=workers,
                      persistent_workers=workers > 0, pin_memory=torch.cuda.is_available())


def add_workers_arg(parser) -> None:
    """``--workers``, shared by train, evaluate and predict; :func:`loader_workers` resolves it."""
    parser.add_argument("--workers", type=workers_count, default=None,
                        help="data loader worker processes, or auto (the default: on CUDA one per free core up "
                             "to 8, so that loading does not starve the GPU; none on CPU)")


def loader_workers(requested: Optional[int], device: torch.device, processes: int = 1) -> int:
    """DataLoader worker processes for ``--workers`` (None: ``auto``).

    ``auto`` on CUDA: one per free core, up to 8, leaving one core per process for the main loop
    (``processes``: a torchrun job's processes on this machine). A scene takes milliseconds of CPU
    to read and rebuild its graph (6.5 ms at the CPU preset, README "Scene cache and training
    throughput"), so one process alone would spend a batch of 32 paper-config scenes' loading time
    on the CPU while the GPU waits. ``auto`` on CPU: none, as the commands always had; the cores run
    torch's threads (the main job asks for one worker, measured faster there)."""
    if requested is not None:
        return requested
    if device.type != "cuda":
        return 0
    cores = (os.cpu_count() or 1) // max(1, processes)
    return max(1, min(8, cores - 1))


# ------------------------------------------------------------ speed options
#: ``--amp`` values: no autocast, bfloat16 autocast (CPU and CUDA), float16 autocast with loss
#: scaling (CUDA; on CPU it falls back to bfloat16, which needs no scaling).
AMP_MODES = ("off", "bf16", "fp16")


def add_speed_args(parser) -> None:
    """``--amp`` and ``--compile``, shared by train, evaluate and predict."""
    parser.add_argument("--amp", choices=AMP_MODES, default="off",
                        help="reduced precision: train runs under bf16 or fp16 autocast (fp16 needs CUDA; on "
                             "CPU it falls back to bf16); evaluate and predict with bf16 cast the weights to "
                             "bf16 once and run without autocast. Losses, metrics, geometry and trajectory "
                             "sums stay float32")
    parser.add_argument("--compile", action="store_true",
                        help="torch.compile the model (dynamic shapes); if compiling fails the command "
                             "says so and runs the model as it is")


def native_bf16(device: torch.device) -> Optional[bool]:
    """Whether ``device`` computes in bf16 natively: a CUDA GPU that supports it, a CPU with
    AVX512-BF16 or AMX. Without it torch emulates bf16 products through float32 conversions: on a
    Xeon with AVX-512 but neither, a ``[1700, 128] x [128, 1792]`` product took 25.5 ms in bf16
    against 8.6 ms in float32 (2026-12-16), where AMX made it 7x faster than float32. None where
    torch cannot say."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type != "cpu":
        return None
    checks = [getattr(torch.cpu, name, None) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
    if any(c is None for c in checks):
        return None
    try:
        return any(bool(c()) for c in checks)
    except RuntimeError:
        return None


class Precision:
    """The autocast (and, for fp16, the loss scaler) that ``--amp`` asks for on ``device``."""

    def __init__(self, amp: str, device: torch.device) -> None:
        if amp not in AMP_MODES:
            raise UserError(f"--amp must be one of {', '.join(AMP_MODES)}, got {amp!r}")
        if amp == "fp16" and device.type != "cuda":
            print(f"note: --amp fp16 needs CUDA; using bf16 on {device.type}", flush=True)
            amp = "bf16"
        self.amp, self.device = amp, device
        self.dtype = {"bf16": torch.bfloat16, "fp16": torch.float16}.get(amp)
        if amp == "bf16" and native_bf16(device) is False:
            print(f"note: this {device.type.upper()} has no native bf16 arithmetic (on CPU: AVX512-BF16 or AMX); "
                  "--amp bf16 is emulated here and runs slower than float32", flush=True)
        self.scaler = torch.amp.GradScaler(device.type, enabled=amp == "fp16")

    def autocast(self):
        return torch.autocast(self.device.type, dtype=self.dtype or torch.float32, enabled=self.dtype is not None)

    def inference_model(self, model: torch.nn.Module) -> torch.nn.Module:
        """``model`` as evaluate and predict run it. Under bf16 its weights are cast to bf16 once,
        in place, and its forward runs without autocast: the model's inputs are cast where they
        enter (geometry stays float32 until it is relative) and trajectories are summed in float32.
        Autocast instead recasts every weight in every forward and runs norms in float32, which made
        a batch-1 forward on CPU slower than float32 (README "Scene cache and training throughput").
        fp16 keeps autocast (its norms need float32); no amp returns the model as it is."""
        if self.amp == "bf16":
            return model.to(torch.bfloat16)
        return model

    def forward_context(self, model: torch.nn.Module):
        """The context a forward of ``model`` runs in: none when its weights are already in this
        precision's dtype (:meth:`inference_model`), else :meth:`autocast`."""
        import contextlib

        param = next(model.parameters(), None)
        if self.dtype is not None and param is not None and param.dtype == self.dtype:
            return contextlib.nullcontext()
        return self.autocast()


class CompiledModel(torch.nn.Module):
    """``torch.compile(module)``, run as the module itself wherever compiling fails.

    The first call compiles; if that raises (no C++ compiler for inductor on CPU, an op the
    backend cannot trace, ...), the reason is printed once and every call runs the module
    eagerly. After one successful compiled call, errors are the model's and are raised.
    ``FFINET_COMPILE_BACKEND`` picks another backend (``eager``, ``aot_eager``: what tests use).
    """

    def __init__(self, module: torch.nn.Module) -> None:
        super().__init__()
        self.module = module
        backend = os.environ.get("FFINET_COMPILE_BACKEND", "inductor")
        # kept out of the module tree (a plain attribute), so parameters are registered once
        self.__dict__["_compiled"] = torch.compile(module, dynamic=True, backend=backend)
        self._proven = False

    def forward(self, *args, **kwargs):
        if self._compiled is None:
            return self.module(*args, **kwargs)
        try:
            out = self._compiled(*args, **kwargs)
        except Exception as exc:
            if self._proven:
                raise
            print(f"note: --compile failed ({type(exc).__name__}: {str(exc).strip().splitlines()[0][:200]}); "
                  "running the model uncompiled", flush=True)
            self.__dict__["_compiled"] = None
            return self.module(*args, **kwargs)
        self._proven = True
        return out


def maybe_compile(module: torch.nn.Module, enabled: bool) -> torch.nn.Module:
    return CompiledModel(module) if enabled else module


# ---------------------------------------------------------------- threads
def runnable_elsewhere(samples: int = 5, interval: float = 0.05) -> Optional[float]:
    """Threads of *other* processes ready to run right now (Linux ``/proc/loadavg``'s instantaneous
    count, minus this one, averaged over a few samples); None where it cannot be read."""
    import time

    counts = []
    for _ in range(samples):
        try:
            running = int(Path("/proc/loadavg").read_text().split()[3].split("/")[0])
        except (OSError, ValueError, IndexError):
            return None
        counts.append(max(0, running - 1))
        time.sleep(interval)
    return sum(counts) / len(counts)


def configure_threads(requested: Optional[int] = None, processes: int = 1, quiet: bool = False) -> int:
    """Set torch's intra-op threads: ``requested`` if given, else the cores not busy with other work.

    torch's OpenMP threads spin while they wait for each other. On cores that other processes
    share, that spinning made a 2-thread training step 3x slower on 2 cores (458 vs 139 ms a scene
    with one thread; README "Threads"). So by default a command counts the threads of other
    processes that are ready to run when it starts and uses only the remaining cores (at least
    one), saying so. A quiet machine gets every core, with the default (fastest) wait policy.
    ``processes`` (a torchrun job's processes on this machine) share the free cores. A set
    ``OMP_NUM_THREADS`` is left as it is. It also calls :func:`keep_freed_memory`.
    """
    keep_freed_memory()
    if requested is not None:
        if requested < 1:
            raise UserError(f"--threads must be at least 1, got {requested}")
        torch.set_num_threads(requested)
        return requested
    if os.environ.get("OMP_NUM_THREADS"):          # the user (or a launcher) already chose
        return torch.get_num_threads()
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    busy = runnable_elsewhere()
    free = cores if busy is None else max(1, min(cores, round(cores - busy)))
    threads = max(1, free // max(1, processes))
    if free < cores and not quiet:
        print(f"note: other processes keep {busy:.1f} of the {cores} cores busy: using {threads} torch thread(s) "
              "(spin-waiting threads on shared cores run several times slower; --threads N overrides)", flush=True)
    torch.set_num_threads(threads)
    return threads


#: glibc mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4
#: whether :func:`keep_freed_memory` took effect (None: not asked yet)
_MALLOC_SET: Optional[bool] = None


def keep_freed_memory() -> bool:
    """Ask glibc's malloc to keep freed memory for reuse instead of giving it back to the system.

    By default an allocation above malloc's mmap threshold (128 KiB, raised as blocks are freed,
    but never past 32 MiB) is a fresh ``mmap`` and goes back to the system when freed, so each
    large CPU tensor of a step (a LaneGCN layer's ``[N R, C]`` sums are ~40 MB at batch 16) is
    page-faulted in again, one 4 KiB page at a time: zeroing 40 MB took 10.6 ms here instead of
    0.9 ms, and CPU-preset training ran at 10.9 scenes/s instead of 15.1 (README, "Scene cache and
    training throughput"). Once called, freed blocks stay in the process and the resident size
    stays near its peak (+27 % peak RSS measured at the CPU preset). Calling it again does nothing;
    ``FFINET_MALLOC=system`` leaves malloc alone. Returns whether the setting took effect: only
    with glibc (no ``libc.so.6`` or no ``mallopt``, as on musl or macOS: False, malloc untouched)."""
    global _MALLOC_SET
    if _MALLOC_SET is None:
        _MALLOC_SET = _set_malloc_options()
    return _MALLOC_SET


def _set_malloc_options() -> bool:
    if os.environ.get("FFINET_MALLOC", "").lower() == "system" or not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
        return bool(libc.mallopt(_M_MMAP_MAX, 0)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, 2 ** 31 - 1))
    except (OSError, AttributeError):          # not glibc
        return False


def add_threads_arg(parser) -> None:
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (default: the cores that other processes leave free)")


# ------------------------------------------------------------ output paths
def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _check_writable_under(path: Path, flag: str) -> None:
    base = _nearest_existing(path.parent if not path.exists() else path)
    if not base.is_dir():
        raise UserError(f"{flag} {path}: {base} is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise UserError(f"{flag} {path}: no permission to write in {base}")


def check_output_dir(path, flag: str = "--out") -> Path:
    """``path`` can be a folder we write into: not an existing file, under a writable folder.
    Checked before any work, so a bad path costs nothing."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{flag} {path}: is a file; a folder is expected")
    _check_writable_under(path, flag)
    return path


def check_output_file(path, flag: str = "--out") -> Path:
    """``path`` can be written as a file: not an existing folder, under a writable folder."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{flag} {path}: is a folder; a file name is expected")
    if path.exists() and not os.access(path, os.W_OK):
        raise UserError(f"{flag} {path}: exists and is not writable")
    _check_writable_under(path.parent if str(path.parent) else Path("."), flag)
    return path
