"""Run settings: thread choice under CPU contention, mixed precision fallbacks."""

import pytest
import torch

from ffinet_pyg import runtime


@pytest.fixture()
def restore_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_usable_cores_take_affinity_and_the_cgroup_quota(tmp_path):
    from ffinet_pyg.runtime import threads

    assert threads.usable_cores({0, 1, 2, 3}, quota=None) == 4
    assert threads.usable_cores(set(range(64)), quota=2.0) == 2         # unpinned, CPU quota of 2
    assert threads.usable_cores(set(range(64)), quota=1.5) == 2         # rounded up
    assert threads.usable_cores({5, 6}, quota=8.0) == 2                 # pinned below the quota
    (tmp_path / "cpu.max").write_text("150000 100000\n")
    assert threads.cgroup_cpu_limit(tmp_path) == 1.5
    (tmp_path / "cpu.max").write_text("max 100000\n")
    assert threads.cgroup_cpu_limit(tmp_path) is None
    v1 = tmp_path / "v1"
    (v1 / "cpu").mkdir(parents=True)
    (v1 / "cpu" / "cpu.cfs_quota_us").write_text("300000\n")
    (v1 / "cpu" / "cpu.cfs_period_us").write_text("100000\n")
    assert threads.cgroup_cpu_limit(v1) == 3.0
    (v1 / "cpu" / "cpu.cfs_quota_us").write_text("-1\n")
    assert threads.cgroup_cpu_limit(v1) is None


def _stat(per_cpu):
    """/proc/stat text with ``{cpu: (busy, idle)}`` jiffies."""
    lines = ["cpu  1 2 3 4 5 6 7 8 9 10"]
    lines += [f"cpu{c} {b} 0 0 {i} 0 0 0 0 0 0" for c, (b, i) in sorted(per_cpu.items())]
    return "\n".join(lines + ["intr 1 2 3"]) + "\n"


def test_busy_cores_count_only_this_process_s_cores():
    """The host's other cores may be saturated; only the cores of this process's affinity count."""
    from ffinet_pyg.runtime import threads

    before = {0: (0, 0), 1: (0, 0), 2: (0, 0), 3: (0, 0)}
    after = {0: (100, 0), 1: (25, 75), 2: (0, 100), 3: (100, 0)}   # 0, 3 full; 1 a quarter; 2 idle
    texts = iter([_stat(before), _stat(after)])
    assert threads.busy_cores({1, 2}, interval=0.0, read=lambda: next(texts)) == pytest.approx(0.25)
    texts = iter([_stat(before), _stat(after)])
    assert threads.busy_cores({0, 1, 2, 3}, interval=0.0, read=lambda: next(texts)) == pytest.approx(2.25)
    texts = iter(["garbage", "garbage"])
    assert threads.busy_cores({0}, interval=0.0, read=lambda: next(texts)) is None
    real = threads.busy_cores(interval=0.05)                       # the real counters can be read here
    assert real is not None and 0.0 <= real <= len(threads._affinity())


def test_thread_choice():
    from ffinet_pyg.runtime.threads import choose_threads

    assert choose_threads(4, 2.2) == 2          # a busy neighbour keeps two cores
    assert choose_threads(4, 0.0) == 4          # a quiet machine: every core
    assert choose_threads(4, 9.0) == 1          # never below one
    assert choose_threads(4, None) == 4         # counters unreadable
    # torchrun: the job's own processes share the cores, measured load is not subtracted again
    assert choose_threads(8, None, processes=2) == 4
    assert choose_threads(2, None, processes=4) == 1


def test_configure_threads(monkeypatch, restore_threads, capsys):
    from ffinet_pyg.runtime import threads

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(threads, "usable_cores", lambda: 4)
    monkeypatch.setattr(threads, "busy_cores", lambda: 2.2)
    assert threads.configure_threads() == 2 and torch.get_num_threads() == 2
    assert "using 2 torch thread(s)" in capsys.readouterr().out
    monkeypatch.setattr(threads, "busy_cores", lambda: pytest.fail("torchrun measures no load"))
    assert threads.configure_threads(processes=2) == 2
    assert threads.configure_threads(3) == 3                                       # --threads wins
    with pytest.raises(runtime.UserError, match="--threads must be at least 1"):
        threads.configure_threads(0)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    torch.set_num_threads(1)
    assert threads.configure_threads() == 1                                        # the user's choice stays


MEMORY_SCRIPT = r"""
import importlib.util, sys
spec = importlib.util.spec_from_file_location("memory", sys.argv[1])
memory = importlib.util.module_from_spec(spec)
spec.loader.exec_module(memory)
def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20
took = memory.keep_freed_memory() if sys.argv[2] == "keep" else False
base = rss_mb()
block = bytearray(64 * 2**20)        # one large allocation, touched, then freed
del block
print(took, round(rss_mb() - base))
"""


def test_keep_freed_memory_keeps_freed_blocks_and_is_not_a_thread_setting(monkeypatch, tmp_path):
    """Where glibc is the allocator, a freed 64 MB block stays in the process with the setting and
    goes back to the system without it; ``FFINET_MALLOC=system`` leaves malloc alone; and
    ``configure_threads`` does not touch the allocator (the commands call it on CPU only)."""
    import subprocess
    import sys
    from pathlib import Path

    from ffinet_pyg.runtime import memory, threads

    script = tmp_path / "mem.py"
    script.write_text(MEMORY_SCRIPT)
    path = str(Path(memory.__file__))

    def run(mode, **env):
        import os
        out = subprocess.run([sys.executable, str(script), path, mode], capture_output=True, text=True,
                             env={**os.environ, **env}, check=True).stdout.split()
        return out[0] == "True", int(out[1])

    took, kept = run("keep")
    if not took:
        pytest.skip("not glibc: mallopt is not available, malloc stays as it is")
    assert kept >= 60
    assert run("plain")[1] <= 4
    assert run("keep", FFINET_MALLOC="system") == (False, run("keep", FFINET_MALLOC="system")[1])
    assert run("keep", FFINET_MALLOC="system")[1] <= 4
    called = []
    monkeypatch.setattr(memory, "_set_malloc_options", lambda: called.append(1) or True)
    monkeypatch.setattr(memory, "_MALLOC_SET", None)
    threads.configure_threads(2)
    assert not called


def test_precision_modes_on_cpu(capsys):
    cpu = torch.device("cpu")
    assert runtime.Precision("off", cpu).dtype is None
    p = runtime.Precision("fp16", cpu)
    assert p.amp == "bf16" and p.dtype is torch.bfloat16 and not p.scaler.is_enabled()
    assert "fp16 needs CUDA" in capsys.readouterr().out
    with p.autocast():
        assert (torch.ones(2, 3) @ torch.ones(3, 2)).dtype is torch.bfloat16
    with pytest.raises(runtime.UserError):
        runtime.Precision("fp8", cpu)


def test_compile_falls_back_to_the_module_when_compiling_fails(monkeypatch, capsys):
    class Broken(torch.nn.Module):
        def forward(self, x):
            return x + 1

    model = runtime.maybe_compile(Broken(), True)

    def fail(*args, **kwargs):
        raise RuntimeError("no compiler here")
    model.__dict__["_compiled"] = fail
    assert torch.equal(model(torch.zeros(2)), torch.ones(2))
    assert "--compile failed (RuntimeError: no compiler here)" in capsys.readouterr().out
    assert torch.equal(model(torch.zeros(2)), torch.ones(2)) and capsys.readouterr().out == ""
    assert runtime.maybe_compile(Broken(), False).__class__ is Broken


def test_budget_plan_stops_and_keeps_a_decayed_last_epoch():
    """Under --time-limit, judged by the longest epoch so far: an epoch that would end past the
    limit is not started, and the last one that fits is flagged (it runs at the decayed rate)."""
    from ffinet_pyg.train import budget_plan

    assert budget_plan(None, 1e9, [100.0]) == (False, False)          # no budget
    assert budget_plan(840.0, 0.0, []) == (False, False)              # nothing to judge by yet
    assert budget_plan(840.0, 180.0, [180.0]) == (False, False)       # 3 more fit
    assert budget_plan(840.0, 540.0, [170.0, 180.0]) == (False, True)  # this one fits, the next would not
    assert budget_plan(840.0, 720.0, [170.0, 180.0, 180.0]) == (True, True)
    # the main job that ended with no decayed epoch (seed 1, sixth session): before its fifth epoch
    # 551 s had passed, the longest epoch was 141 s, and two more fitted by 7 s at face value; the
    # fifth then took 159 s. With the margin the fifth is the decayed one.
    assert budget_plan(840.0, 551.0, [127.0, 124.0, 114.0, 141.0], margin=0.0) == (False, False)
    assert budget_plan(840.0, 551.0, [127.0, 124.0, 114.0, 141.0]) == (False, True)
    # a margin never stops an epoch that fits at face value, and far from the end flags nothing
    assert budget_plan(840.0, 690.0, [141.0], margin=0.5) == (False, True)
    assert budget_plan(840.0, 300.0, [141.0]) == (False, False)
    # brute force: last exactly when two more epochs at (1 + margin) x the longest would pass the limit
    for elapsed in range(0, 840, 7):
        for longest in (50.0, 141.0, 200.0):
            stop, last = budget_plan(840.0, float(elapsed), [longest])
            assert stop == (elapsed + longest > 840.0)
            assert last == (elapsed + 2 * 1.15 * longest > 840.0)


def test_epoch_batches_is_the_longest_epoch_that_lets_min_epochs_fit():
    """--min-epochs: the batches an epoch may have are the most for which the epochs still owed, each
    with its validation, fit the budget's margin (brute force over every count); None where whole
    epochs fit, at least one batch however tight the budget."""
    import random

    from ffinet_pyg.train import EPOCH_SIZE_MARGIN, epoch_batches

    rng = random.Random(0)
    for _ in range(500):
        n, full = rng.randint(1, 5), rng.randint(1, 300)
        remaining, per_batch, val = rng.uniform(-50, 900), rng.uniform(0.01, 2.0), rng.uniform(0, 60)
        got = epoch_batches(n, remaining, per_batch, full, val)
        if n * (full * per_batch + val) <= remaining:
            assert got is None
            continue
        fits = [b for b in range(1, full + 1) if n * (b * per_batch + val) <= EPOCH_SIZE_MARGIN * remaining + 1e-9]
        assert got == (max(fits) if fits else 1)
    # the main job's shape: 188 batches and a 30 s validation; 800 s left fit 3 whole epochs at 0.6 s a
    # batch (3 x 143 s); at 2.0 s a batch, 3 epochs of 105 batches (3 x 240 s = 0.9 x 800 s)
    assert epoch_batches(3, 800.0, 0.6, 188, 30.0) is None
    assert epoch_batches(3, 800.0, 2.0, 188, 30.0) == 105
    assert epoch_batches(0, 800.0, 2.0, 188, 30.0) is None


def test_next_epoch_seconds_is_the_slowest_rate_at_the_new_size():
    """The budget judges a resized epoch by the slowest batch rate so far and the longest
    validation: an epoch cut short is not mistaken for the cost of the next, nor a long one."""
    from ffinet_pyg.train import next_epoch_seconds

    costs = [(150.4, 188, 8.0), (55.0, 100, 6.0)]       # 0.80 s a batch, then 0.55
    assert next_epoch_seconds(costs, 100) == pytest.approx(0.8 * 100 + 8.0)
    assert next_epoch_seconds(costs[:1], 188) == pytest.approx(158.4)   # one size: the longest epoch


def test_geometric_schedule_plans_the_epochs_that_fit():
    """lr_schedule "geometric": lr at the first epoch, lr_decayed at the last planned one, the same
    factor between epochs; under a budget the plan is the epochs that fit, judged again each epoch."""
    import math

    from ffinet_pyg import FFINetConfig
    from ffinet_pyg.train import geometric_lr, planned_epochs

    cfg = FFINetConfig(epochs=6, lr=1e-3, lr_decayed=1e-4, lr_schedule="geometric")
    lrs = [geometric_lr(cfg, e, 4) for e in range(5)]
    assert lrs[0] == 1e-3 and lrs[3] == lrs[4] == 1e-4
    assert all(math.isclose(lrs[e + 1] / lrs[e], 10 ** (-1 / 3)) for e in range(3))
    assert geometric_lr(cfg, 0, 1) == 1e-3                         # one planned epoch: no decay
    assert planned_epochs(cfg, 0, 840.0, 0.0, []) == 6             # nothing to judge by: the config's
    assert planned_epochs(cfg, 1, 840.0, 190.0, [190.0]) == 4      # 650 s left: 3 more of 190 s
    assert planned_epochs(cfg, 3, 840.0, 700.0, [190.0, 200.0, 180.0]) == 4   # none more fits: this one is last
    assert planned_epochs(cfg, 1, None, 190.0, [190.0]) == 6
    assert planned_epochs(cfg, 1, 1e6, 10.0, [10.0]) == 6          # never beyond cfg.epochs
    with pytest.raises(Exception, match="lr_schedule"):
        FFINetConfig(lr_schedule="linear")


def test_cosine_schedule_against_its_formula():
    """lr_schedule "cosine": lr at the first epoch, lr_decayed at the last planned one and after,
    half a cosine between (the mid-point halfway), never rising."""
    import math

    from ffinet_pyg import FFINetConfig
    from ffinet_pyg.train import cosine_lr

    cfg = FFINetConfig(epochs=7, lr=1e-3, lr_decayed=1e-4, lr_schedule="cosine")
    lrs = [cosine_lr(cfg, e, 5) for e in range(7)]
    assert lrs[0] == 1e-3 and lrs[4] == lrs[5] == lrs[6] == 1e-4
    assert math.isclose(lrs[2], 5.5e-4)
    for e in range(4):
        assert math.isclose(lrs[e], 1e-4 + 0.5 * 9e-4 * (1 + math.cos(math.pi * e / 4)))
    assert all(b < a for a, b in zip(lrs[:4], lrs[1:5]))
    assert cosine_lr(cfg, 0, 1) == 1e-3


def test_bf16_inference_model_casts_once_and_matches_float32(synthetic_root, capsys):
    """evaluate / predict with --amp bf16: the weights are cast to bf16 once and the forward runs
    without autocast (its products are bf16, not recast per call); trajectories come out float32
    and close to the float32 model's, with the same K = 6 set to rounding."""
    from torch_geometric.data import Batch

    from ffinet_pyg import FFINet, FFINetConfig
    from ffinet_pyg.data import process_scene

    cfg = FFINetConfig(hidden=32, lane_points=5, actor_channels=(16, 32, 32))
    batch = Batch.from_data_list([process_scene(p, cfg) for p in sorted((synthetic_root / "train").iterdir())[:2]])
    torch.manual_seed(0)
    model = FFINet(cfg).eval()
    p = runtime.Precision("bf16", torch.device("cpu"))
    low = p.inference_model(FFINet(cfg).eval())
    low.load_state_dict(model.state_dict())               # a float32 state loads into the bf16 model
    assert all(t.dtype is torch.bfloat16 for t in low.parameters())
    assert all(t.dtype is torch.float32 for t in model.parameters())      # the source model is not touched
    products = []
    with torch.no_grad():
        ref = model(batch)
        with p.forward_context(low):
            assert not torch.is_autocast_enabled("cpu")
            handle = torch.nn.modules.module.register_module_forward_hook(
                lambda m, i, o: products.append(o.dtype) if isinstance(m, torch.nn.Linear) else None)
            try:
                out = low(batch)
            finally:
                handle.remove()
        with p.forward_context(model):                      # float32 weights: autocast, as train's validation
            assert torch.is_autocast_enabled("cpu")
    assert products and set(products) == {torch.bfloat16}
    assert out.traj.dtype is torch.float32 and out.init_traj.dtype is torch.float32
    err = (out.traj - ref.traj).norm(dim=-1).mean() / ref.traj.norm(dim=-1).mean()
    assert err < 0.03, err
    torch.testing.assert_close(out.prob.float(), ref.prob, atol=0.03, rtol=0)


def test_loader_workers_auto_feeds_a_gpu_and_keeps_cpu_runs_as_they_were(monkeypatch):
    """``--workers auto``: on CUDA one worker per free core (one left per process), at most 8 and at
    least 1; on CPU none; a given count is kept. The flag takes ``auto`` or a count, nothing else."""
    import argparse

    from ffinet_pyg.cli import workers_count
    from ffinet_pyg.runtime import loading

    cuda, cpu = torch.device("cuda"), torch.device("cpu")
    for cores, processes, want in ((16, 1, 8), (16, 4, 3), (4, 1, 3), (2, 2, 1), (1, 1, 1)):
        monkeypatch.setattr(loading, "usable_cores", lambda c=cores: c)
        assert runtime.loader_workers(None, cuda, processes) == want, (cores, processes)
    assert runtime.loader_workers(None, cpu) == 0
    assert runtime.loader_workers(3, cuda) == 3 and runtime.loader_workers(0, cuda) == 0
    assert workers_count("auto") is None and workers_count("AUTO") is None and workers_count("2") == 2
    for bad in ("-1", "two", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            workers_count(bad)


def test_step_batches_split_a_batch_into_consecutive_runs_of_its_scenes():
    """``Trainer._step_batches``: a loaded batch is one step, or, once --min-epochs has shrunk the
    epochs and ``short_run_batch_size`` is below the batch size, ceil(batch / short) steps whose
    scenes, in order, are the batch's (checked against the scenes themselves); a batch holding fewer
    scenes than that count stays one step."""
    from types import SimpleNamespace

    from torch_geometric.data import Batch, HeteroData

    from ffinet_pyg.config import FFINetConfig
    from ffinet_pyg.runtime.devices import Distributed
    from ffinet_pyg.train import Trainer

    def scene(i):
        d = HeteroData()
        d["agent"].x = torch.full((i + 1, 3), float(i))
        d["lane"].x = torch.full((2 * i + 1, 2), float(-i))
        d["agent", "a2a", "agent"].edge_index = torch.tensor([[0], [i]])
        d.scenario_id = f"s{i}"
        return d

    scenes = [scene(i) for i in range(5)]
    batch = Batch.from_data_list(scenes)
    trainer = SimpleNamespace(cfg=FFINetConfig(batch_size=32, short_run_batch_size=16), epoch_batches=3,
                              dist=Distributed(), device=torch.device("cpu"))
    trainer._splits_batches = lambda: Trainer._splits_batches(trainer)
    parts = Trainer._step_batches(trainer, batch)
    assert [p.num_graphs for p in parts] == [2, 3]
    got = [d for p in parts for d in p.to_data_list()]
    assert [d.scenario_id for d in got] == [d.scenario_id for d in scenes]
    for d, ref in zip(got, scenes):
        for key in ("agent", "lane"):
            assert torch.equal(d[key].x, ref[key].x)
        assert torch.equal(d["agent", "a2a", "agent"].edge_index, ref["agent", "a2a", "agent"].edge_index)
    trainer.cfg.short_run_batch_size = 12                  # ceil(32 / 12) = 3 steps
    assert [p.num_graphs for p in Trainer._step_batches(trainer, batch)] == [2, 1, 2]
    one = Batch.from_data_list(scenes[:1])
    assert Trainer._step_batches(trainer, one) == [one]    # fewer scenes than steps
    trainer.epoch_batches = None                           # epochs not shrunk: a step a batch
    assert Trainer._step_batches(trainer, batch) == [batch]
    trainer.epoch_batches, trainer.cfg.short_run_batch_size = 3, 0
    assert Trainer._step_batches(trainer, batch) == [batch]
