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

    cuda, cpu = torch.device("cuda"), torch.device("cpu")
    for cores, processes, want in ((16, 1, 8), (16, 4, 3), (4, 1, 3), (2, 2, 1), (1, 1, 1)):
        monkeypatch.setattr(runtime.os, "cpu_count", lambda c=cores: c)
        assert runtime.loader_workers(None, cuda, processes) == want, (cores, processes)
    assert runtime.loader_workers(None, cpu) == 0
    assert runtime.loader_workers(3, cuda) == 3 and runtime.loader_workers(0, cuda) == 0
    assert workers_count("auto") is None and workers_count("AUTO") is None and workers_count("2") == 2
    for bad in ("-1", "two", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            workers_count(bad)
