"""Run settings: thread choice under CPU contention, mixed precision fallbacks."""

import pytest
import torch

from ffinet_pyg import runtime


@pytest.fixture()
def restore_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_threads_leave_busy_cores_alone(monkeypatch, restore_threads, capsys):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(runtime.os, "sched_getaffinity", lambda _pid: set(range(4)))
    monkeypatch.setattr(runtime, "runnable_elsewhere", lambda: 2.2)
    assert runtime.configure_threads() == 2 and torch.get_num_threads() == 2
    assert "using 2 torch thread(s)" in capsys.readouterr().out
    monkeypatch.setattr(runtime, "runnable_elsewhere", lambda: 0.0)
    assert runtime.configure_threads() == 4 and capsys.readouterr().out == ""     # quiet: every core
    assert runtime.configure_threads(processes=2) == 2                             # torchrun shares them
    monkeypatch.setattr(runtime, "runnable_elsewhere", lambda: 9.0)
    assert runtime.configure_threads(quiet=True) == 1                              # never below one
    assert runtime.configure_threads(3) == 3                                       # --threads wins
    with pytest.raises(runtime.UserError, match="--threads must be at least 1"):
        runtime.configure_threads(0)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    torch.set_num_threads(1)
    assert runtime.configure_threads() == 1                                        # the user's choice stays


def test_runnable_elsewhere_reads_proc():
    busy = runtime.runnable_elsewhere(samples=2, interval=0.0)
    assert busy is None or busy >= 0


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
