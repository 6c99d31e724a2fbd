"""How many torch CPU threads a command uses (:func:`configure_threads`).

torch's OpenMP threads spin while they wait for each other. On cores that other work shares, that
spinning made a 2-thread training step 3-15x slower on 2 cores; so by default a command uses only
the cores it may run on that are not busy when it starts. Three things decide it, each read where
a container or launcher actually sets it:

* **the cores this process may use** (:func:`usable_cores`): its CPU affinity
  (``sched_getaffinity``: a pinned container, ``taskset``), capped by a cgroup CPU quota
  (``cpu.max`` in cgroup v2, ``cpu.cfs_quota_us`` / ``cpu.cfs_period_us`` in v1, rounded up), so an
  unpinned container with a quota of 2 CPUs on a 64-core host gets 2, not 64;
* **how busy those cores are** (:func:`busy_cores`): the non-idle share of just those cores over a
  short interval, from ``/proc/stat``'s per-CPU counters, not the host-wide run queue of
  ``/proc/loadavg`` (which counts every other core of a big host: in a pinned container it made a
  quiet pair of cores look full);
* **the processes of this job** (``processes``, a torchrun job's processes on this machine): they
  share the usable cores equally, and nothing is measured then, since the sibling ranks starting
  at the same moment would be counted as someone else's load and the cores divided twice.

``OMP_NUM_THREADS`` set by the user or a launcher, or ``--threads N``, wins over all of it.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Dict, Optional, Set, Tuple

import torch

from ..errors import UserError


def _affinity() -> Set[int]:
    try:
        return set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return set(range(os.cpu_count() or 1))


def cgroup_cpu_limit(root: Path = Path("/sys/fs/cgroup")) -> Optional[float]:
    """The CPU quota of this process's cgroup in CPUs (``quota / period``), or None where none is set
    or none can be read. cgroup v2 first (``cpu.max``: ``"max 100000"`` means no limit), then v1."""
    try:
        text = (root / "cpu.max").read_text().split()
        if text and text[0] != "max":
            return int(text[0]) / int(text[1])
        if text:
            return None
    except (OSError, ValueError, IndexError):
        pass                          # no readable cgroup v2 limit: try v1
    try:
        quota = int((root / "cpu" / "cpu.cfs_quota_us").read_text())
        period = int((root / "cpu" / "cpu.cfs_period_us").read_text())
        return quota / period if quota > 0 and period > 0 else None
    except (OSError, ValueError):
        return None


def usable_cores(affinity: Optional[Set[int]] = None, quota: Optional[float] = -1.0) -> int:
    """Cores this process may run on: its affinity, capped by the cgroup quota (rounded up)."""
    cores = len(affinity if affinity is not None else _affinity())
    limit = cgroup_cpu_limit() if quota == -1.0 else quota
    if limit is not None and limit > 0:
        cores = min(cores, max(1, math.ceil(limit - 1e-9)))
    return max(1, cores)


def _cpu_times(stat: str) -> Dict[int, Tuple[int, int]]:
    """``{cpu: (busy, total)}`` jiffies from ``/proc/stat`` text (idle and iowait count as idle)."""
    out = {}
    for line in stat.splitlines():
        if not line.startswith("cpu") or line.startswith("cpu "):
            continue
        name, *fields = line.split()
        try:
            vals = [int(v) for v in fields]
            cpu = int(name[3:])
        except ValueError:
            continue
        idle = vals[3] + (vals[4] if len(vals) > 4 else 0)
        total = sum(vals[:8])                      # guest time is already inside user / nice
        out[cpu] = (total - idle, total)
    return out


def busy_cores(cpus: Optional[Set[int]] = None, interval: float = 0.2, read=None) -> Optional[float]:
    """How many of ``cpus`` (default: this process's affinity) other work keeps busy: their summed
    non-idle share over ``interval`` seconds, from ``/proc/stat``. This process sleeps meanwhile, so
    it counts others only. None where the counters cannot be read. ``read`` (tests) returns the
    text of ``/proc/stat``."""
    read = read or (lambda: Path("/proc/stat").read_text())
    cpus = cpus if cpus is not None else _affinity()
    try:
        first = _cpu_times(read())
        time.sleep(interval)
        second = _cpu_times(read())
    except OSError:
        return None
    busy = 0.0
    seen = 0
    for c in cpus:
        if c in first and c in second:
            d_busy = second[c][0] - first[c][0]
            d_total = second[c][1] - first[c][1]
            if d_total > 0:
                busy += min(1.0, max(0.0, d_busy / d_total))
                seen += 1
    return busy if seen else None


def choose_threads(cores: int, busy: Optional[float], processes: int = 1) -> int:
    """Threads per process: ``cores`` shared by ``processes``; a lone process leaves the cores that
    other work keeps busy (rounded) alone. Never below one."""
    if processes > 1:
        return max(1, cores // processes)
    free = cores if busy is None else max(1, min(cores, round(cores - busy)))
    return free


def configure_threads(requested: Optional[int] = None, processes: int = 1, quiet: bool = False) -> int:
    """Set torch's intra-op threads: ``requested`` if given, else :func:`choose_threads` of the
    usable cores (module docstring), saying so when it leaves busy cores alone. Returns the count."""
    if requested is not None:
        if requested < 1:
            raise UserError(f"--threads must be at least 1, got {requested}")
        torch.set_num_threads(requested)
        return requested
    if os.environ.get("OMP_NUM_THREADS"):          # the user (or a launcher) already chose
        return torch.get_num_threads()
    cores = usable_cores()
    busy = busy_cores() if processes <= 1 else None
    threads = choose_threads(cores, busy, processes)
    if processes <= 1 and threads < cores and not quiet:
        print(f"note: other work keeps {busy:.1f} of this process's {cores} cores busy: using {threads} torch "
              "thread(s) (spin-waiting threads on shared cores run several times slower; --threads N overrides)",
              flush=True)
    torch.set_num_threads(threads)
    return threads
