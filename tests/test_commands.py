"""End to end: train -> evaluate -> predict -> visualize, resume after SIGKILL, DDP, bad input."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from ffinet_pyg.checkpoint import load_checkpoint

SMALL = ["--hidden", "32", "--batch-size", "4", "--no-progress"]


def run_subprocess(module, *args, env=None, timeout=600):
    """``python -m module args`` in a process of its own: for what needs one (a kill, torchrun)."""
    full_env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore", **(env or {}))
    return subprocess.run([sys.executable, "-m", module, *map(str, args)], capture_output=True, text=True,
                          env=full_env, timeout=timeout)


def run_module(module, *args, env=None):
    """``python -m module args`` run in this process (``module.main(argv)``), its exit status and
    output captured like a subprocess's: the same code path without a fresh interpreter importing
    torch each time. Threads and the environment are put back afterwards."""
    import contextlib
    import importlib
    import io
    import types

    main = importlib.import_module(module).main
    out, err = io.StringIO(), io.StringIO()
    saved_env, threads = dict(os.environ), torch.get_num_threads()
    os.environ.update({"OMP_NUM_THREADS": "1", **(env or {})})
    torch.set_num_threads(1)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main([str(a) for a in args])
            except SystemExit as exc:          # argparse errors
                code = exc.code if isinstance(exc.code, int) else 1
    finally:
        os.environ.clear()
        os.environ.update(saved_env)
        torch.set_num_threads(threads)
    return types.SimpleNamespace(returncode=code, stdout=out.getvalue(), stderr=err.getvalue())


@pytest.fixture(scope="module")
def data_root(tmp_path_factory, sample_dir):
    """train: the real sample + 7 synthetic scenes; val: the real sample + 2 synthetic scenes."""
    from ffinet_pyg.data.synthetic import write_synthetic_scenario

    root = tmp_path_factory.mktemp("data")
    for split, n, offset in (("train", 7, 0), ("val", 2, 100)):
        (root / split).mkdir()
        (root / split / sample_dir.name).symlink_to(sample_dir)     # read in place, never copied
        for i in range(n):
            write_synthetic_scenario(root / split, f"{split}-{i:03d}", seed=offset + i, num_agents=10,
                                     num_roads=2, segments_per_lane=5)
    return root


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_train_evaluate_predict_visualize(data_root, tmp_path):
    run = tmp_path / "run"
    res = run_module("ffinet_pyg.train", "--data-root", data_root, "--out", run, "--epochs", 2, *SMALL,
                     "--batch-size", 2)
    assert res.returncode == 0, res.stderr
    epochs = read_csv(run / "metrics.csv")
    assert len(epochs) == 2 and len(read_csv(run / "steps.csv")) == 8
    assert float(epochs[1]["train_total"]) < float(epochs[0]["train_total"]), "the training loss does not fall"
    for name in ("best.pt", "last.pt", "config.json", "summary.json", "curves.png"):
        assert (run / name).is_file(), name
    state = load_checkpoint(run / "last.pt")
    assert state["epoch"] == 2 and state["config"].hidden == 32 and state["config"].lr_decay_epoch == 2

    metrics_file = tmp_path / "metrics.json"
    res = run_module("ffinet_pyg.evaluate", "--data-root", data_root, "--split", "val",
                     "--checkpoint", run / "best.pt", "--out", metrics_file, "--breakdown")
    assert res.returncode == 0, res.stderr
    for label in ("b-minFDE(6)", "minFDE(1)", "avgMinFDE", "actorCR", "constant velocity", "FFINet",
                  "Per agent group", "top-1 acc", "stopped", "type:vehicle"):
        assert label in res.stdout
    metrics = json.loads(metrics_file.read_text())
    groups = metrics["breakdown"]["FFINet"]
    assert groups["focal"]["agents"] == 3
    assert groups["moving"]["agents"] + groups["stopped"]["agents"] == groups["all"]["agents"]
    assert abs(groups["focal"]["minFDE_k6"] - metrics["minFDE_k6"]) < 1e-4   # the same agents, the same metric
    keys = ["minADE_k1", "minFDE_k1", "MR_k1", "minADE_k6", "minFDE_k6", "MR_k6", "brier_minFDE_k6",
            "avgMinADE", "avgMinFDE", "actorMR", "actorCR", "avgBrierMinFDE", "num_scenarios"]
    assert all(np.isfinite(metrics[k]) for k in keys) and metrics["num_scenarios"] == 3
    assert set(metrics["baselines"]) == {"constant-velocity", "lane-following", "lane-paths"}
    for name, base in metrics["baselines"].items():
        assert set(keys) <= set(base) and base["num_scenarios"] == 3, name
    assert metrics["split"] == "val" and "lane paths (K=6)" in res.stdout and "lane following" in res.stdout
    assert metrics["minFDE_k6"] <= metrics["minFDE_k1"]
    # the mode ranking is a decoding choice: any checkpoint runs with either, the K = 6 set unchanged
    res = run_module("ffinet_pyg.evaluate", "--data-root", data_root, "--split", "val", "--checkpoint",
                     run / "best.pt", "--out", tmp_path / "plain.json", "--mode-ranking", "probability")
    assert res.returncode == 0, res.stderr
    plain = json.loads((tmp_path / "plain.json").read_text())
    assert metrics["config"]["mode_ranking"] == "min_risk" and plain["config"]["mode_ranking"] == "probability"
    assert abs(plain["minFDE_k6"] - metrics["minFDE_k6"]) < 1e-5

    sub = tmp_path / "sub"
    res = run_module("ffinet_pyg.predict", "--data-root", data_root / "val", "--checkpoint", run / "best.pt",
                     "--out", sub)
    assert res.returncode == 0, res.stderr
    from av2.datasets.motion_forecasting.eval.submission import ChallengeSubmission
    from av2.datasets.motion_forecasting.scenario_serialization import load_argoverse_scenario_parquet

    single = ChallengeSubmission.from_parquet(sub / "single_agent_submission.parquet").predictions
    multi = ChallengeSubmission.from_parquet(sub / "multi_agent_submission.parquet").predictions
    for folder in sorted((data_root / "val").iterdir()):
        scen = load_argoverse_scenario_parquet(next(folder.glob("scenario_*.parquet")))
        scored = {t.track_id for t in scen.tracks if t.category.value >= 2
                  and any(s.timestep == 49 for s in t.object_states)}
        probs, tracks = single[scen.scenario_id]
        assert list(tracks) == [scen.focal_track_id] and np.isclose(probs.sum(), 1.0)
        assert tracks[scen.focal_track_id].shape == (6, 60, 2)
        probs, tracks = multi[scen.scenario_id]
        assert set(tracks) == scored and np.isclose(probs.sum(), 1.0)
        # city frame: the focal track starts next to its last observed position
        focal = next(t for t in scen.tracks if t.track_id == scen.focal_track_id)
        last = np.array(next(s.position for s in focal.object_states if s.timestep == 49))
        assert np.linalg.norm(single[scen.scenario_id][1][scen.focal_track_id][:, 0] - last, axis=-1).max() < 30

    viz = tmp_path / "viz"
    # a folder of scenario folders is read as its own split, as evaluate reads it
    res = run_module("ffinet_pyg.visualize", "--data-root", data_root / "val",
                     "--checkpoint", run / "best.pt", "--out", viz, "--scenario", "val-000")
    assert res.returncode == 0, res.stderr
    import matplotlib.image as mpimg

    img = mpimg.imread(viz / "val-000.png")
    ink = (img[..., :3].mean(-1) < 0.9).mean()
    assert img.shape[0] > 300 and 0.005 < ink < 0.9, ink
    colours = img[..., :3].reshape(-1, 3)
    assert ((colours[:, 0] > 0.8) & (colours[:, 1] < 0.3)).any(), "no red ground truth drawn"
    assert ((colours[:, 1] > 0.4) & (colours[:, 0] < 0.3)).any(), "no green prediction drawn"


def _weights(path):
    return load_checkpoint(path)["model"]


@pytest.mark.slow
@pytest.mark.parametrize("ema", [0.0, 0.9], ids=["raw", "weight-average"])
def test_resume_after_sigkill_equals_uninterrupted_run(data_root, tmp_path, ema):
    """With the weight average on, both the average (``model``) and the weights training goes on
    from (``train_model``) must come back exactly."""
    base = ["--data-root", data_root, "--hidden", 32, "--batch-size", 2, "--no-progress", "--ema-decay", ema]
    args = [*base, "--epochs", 3]
    ref = run_module("ffinet_pyg.train", *args, "--out", tmp_path / "ref")
    assert ref.returncode == 0, ref.stderr

    run = tmp_path / "killed"
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore")
    proc = subprocess.Popen([sys.executable, "-m", "ffinet_pyg.train", *map(str, args), "--out", str(run)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:     # wait for epoch 1's checkpoint ...
        if (run / "metrics.csv").exists() and len(read_csv(run / "metrics.csv")) >= 1:
            break
        time.sleep(0.02)
    steps_before = len(read_csv(run / "steps.csv"))
    while time.time() < deadline and proc.poll() is None:     # ... then one step into epoch 2
        if len(read_csv(run / "steps.csv")) > steps_before:
            break
        time.sleep(0.01)
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    state = load_checkpoint(run / "last.pt")
    assert state["epoch"] == 1, "killed mid-epoch 2: the checkpoint is epoch 1's"

    res = run_module("ffinet_pyg.train", *args, "--out", run, "--resume")
    assert res.returncode == 0, res.stderr
    assert "resuming" in res.stdout
    ref_state, state = load_checkpoint(tmp_path / "ref" / "last.pt"), load_checkpoint(run / "last.pt")
    keys = ["model", "train_model"] if ema else ["model"]
    assert ("train_model" in state) == bool(ema)
    for key in keys:
        a, b = ref_state[key], state[key]
        for k in a:
            assert torch.equal(a[k], b[k]), (key, k)
    if ema:     # the average is what was validated and kept, not the raw weights
        assert any(not torch.equal(state["model"][k], state["train_model"][k]) for k in state["model"])
        # best.pt's weights score what its epoch's validation recorded
        best = load_checkpoint(run / "best.pt")
        out = tmp_path / "best_eval.json"
        res = run_module("ffinet_pyg.evaluate", "--data-root", data_root, "--split", "val",
                         "--checkpoint", run / "best.pt", "--out", out)
        assert res.returncode == 0, res.stderr
        assert json.loads(out.read_text())["brier_minFDE_k6"] == pytest.approx(best["extra"]["best"], rel=1e-5)
    assert len(read_csv(run / "metrics.csv")) == 3
    assert [r["total"] for r in read_csv(run / "steps.csv")] == [r["total"] for r in read_csv(tmp_path / "ref" / "steps.csv")]

    # resuming must not silently change the schedule
    res = run_module("ffinet_pyg.train", *base, "--epochs", 5, "--out", run, "--resume")
    assert res.returncode == 2 and "would change the run's config" in res.stderr


@pytest.mark.slow
def test_ddp_two_processes_match_one_process(data_root, tmp_path):
    # young-track augmentation draws from each process's generator over its own share of the batch,
    # so it cuts other agents with two processes than with one: off here, where the sums are compared
    args = ["--data-root", data_root, "--epochs", 1, "--device", "cpu", "--val-split", "none", *SMALL,
            "--young-track-rate", 0]
    one = run_module("ffinet_pyg.train", *args, "--out", tmp_path / "one")
    assert one.returncode == 0, one.stderr
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore")
    two = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
                          "-m", "ffinet_pyg.train", *map(str, args), "--out", str(tmp_path / "two")],
                         capture_output=True, text=True, env=env, timeout=600)
    assert two.returncode == 0, two.stderr[-3000:]
    assert "x2" in two.stdout
    s1, s2 = read_csv(tmp_path / "one" / "steps.csv"), read_csv(tmp_path / "two" / "steps.csv")
    assert len(s1) == len(s2) == 2
    for a, b in zip(s1, s2):
        assert a["scenes"] == b["scenes"] == "4"
        for k in ("total", "reg", "end", "cls", "init"):
            assert float(a[k]) == pytest.approx(float(b[k]), abs=1e-5, rel=1e-5), (k, a[k], b[k])
    # (weights are not compared: Adam turns float noise in near-zero gradients into +-lr steps)


@pytest.mark.slow
def test_ddp_bad_data_root_stops_every_process(tmp_path):
    # process 0 fails to open the data: the other process must stop too, not wait at a barrier
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore")
    res = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
                          "-m", "ffinet_pyg.train", "--data-root", str(tmp_path / "nowhere"), "--device", "cpu",
                          "--out", str(tmp_path / "r")], capture_output=True, text=True, env=env, timeout=180)
    assert res.returncode != 0
    assert "data root" in res.stderr and "not found" in res.stderr
    assert "process 0 could not open the data" in res.stderr


def test_bad_input_messages(data_root, tmp_path):
    res = run_module("ffinet_pyg.train", "--data-root", tmp_path / "nowhere", "--out", tmp_path / "r")
    assert res.returncode == 2 and "data root" in res.stderr and "not found" in res.stderr
    (tmp_path / "empty" / "train").mkdir(parents=True)
    res = run_module("ffinet_pyg.train", "--data-root", tmp_path / "empty", "--out", tmp_path / "r")
    assert res.returncode == 2 and "no scenario folders" in res.stderr
    res = run_module("ffinet_pyg.train", "--data-root", data_root, "--train-split", "tain", "--out", tmp_path / "r")
    assert res.returncode == 2 and "split 'tain' not found" in res.stderr and "train" in res.stderr
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00" * 100)
    res = run_module("ffinet_pyg.evaluate", "--data-root", data_root, "--split", "val", "--checkpoint", bad)
    assert res.returncode == 2 and "not a readable checkpoint" in res.stderr
    torch.save({"weights": torch.zeros(3)}, bad)
    res = run_module("ffinet_pyg.evaluate", "--data-root", data_root, "--split", "val", "--checkpoint", bad)
    assert res.returncode == 2 and "not an ffinet-pyg checkpoint" in res.stderr


def test_corrupt_cached_scene_stops_training(data_root, tmp_path):
    import shutil

    root = tmp_path / "root"
    shutil.copytree(data_root / "train", root / "train", symlinks=True)
    cache = tmp_path / "cache"
    res = run_module("ffinet_pyg.preprocess", root, "--split", "train", "--cache", cache, "--no-progress")
    assert res.returncode == 0, res.stderr
    victim = next(cache.glob("train-*/train-001.pt"))
    victim.write_bytes(b"broken")
    res = run_module("ffinet_pyg.train", "--data-root", root, "--cache", cache, "--out", tmp_path / "r",
                     "--epochs", 1, *SMALL)
    assert res.returncode == 1 and "train-001.pt: corrupt cached scene" in res.stderr


def test_nan_loss_stops_before_overwriting_the_good_checkpoint(data_root, tmp_path, monkeypatch):
    from ffinet_pyg import losses, train

    calls = {"n": 0}
    real = losses.FFINetLoss.partial

    def poisoned(self, out, data):
        part = real(self, out, data)
        calls["n"] += 1
        if calls["n"] > 2:                    # epoch 1 has 2 steps; epoch 2 turns NaN
            part["reg"] = part["reg"] * float("nan")
        return part

    monkeypatch.setattr(losses.FFINetLoss, "partial", poisoned)
    run = tmp_path / "run"
    code = train.main(["--data-root", str(data_root), "--out", str(run), "--epochs", "2", "--val-split", "none",
                       *SMALL])
    assert code == 1
    state = load_checkpoint(run / "last.pt")
    assert state["epoch"] == 1
    assert all(torch.isfinite(v).all() for v in state["model"].values())


def test_amp_and_compile_run_on_cpu(data_root, tmp_path):
    """--amp bf16 (and fp16, which falls back to bf16 on CPU) runs train, evaluate and predict on CPU,
    and train runs with --compile. A bf16 forward stays close to the float32 one: the same model, in lower precision."""
    from torch_geometric.data import Batch

    from ffinet_pyg import FFINet, FFINetConfig
    from ffinet_pyg.data import process_scene
    from ffinet_pyg.runtime import Precision

    run = tmp_path / "run"
    # compiling is most of this test's time, so only train compiles (forward and backward); predict's
    # --compile goes through the same runtime.maybe_compile
    res = run_module("ffinet_pyg.train", "--data-root", data_root, "--out", run, "--epochs", 1, *SMALL,
                     "--amp", "fp16", "--compile", "--val-split", "none", env={"FFINET_COMPILE_BACKEND": "eager"})
    assert res.returncode == 0, res.stderr
    assert "fp16 needs CUDA; using bf16" in res.stdout
    summary = json.loads((run / "summary.json").read_text())
    assert summary["amp"] == "bf16" and summary["compile"] is True
    assert np.isfinite(summary["last"]["train_total"])
    res = run_module("ffinet_pyg.evaluate", "--data-root", data_root, "--split", "val", "--checkpoint",
                     run / "last.pt", "--amp", "bf16", "--out", tmp_path / "m.json")
    assert res.returncode == 0, res.stderr
    assert np.isfinite(json.loads((tmp_path / "m.json").read_text())["minFDE_k6"])
    res = run_module("ffinet_pyg.predict", "--data-root", data_root, "--split", "val", "--checkpoint",
                     run / "last.pt", "--amp", "bf16", "--out", tmp_path / "sub")
    assert res.returncode == 0, res.stderr

    cfg = FFINetConfig(hidden=32, lane_points=5)
    batch = Batch.from_data_list([process_scene(p, cfg) for p in sorted((data_root / "val").iterdir())])
    torch.manual_seed(0)
    model = FFINet(cfg).eval()
    with torch.no_grad():
        ref = model(batch)
        with Precision("bf16", torch.device("cpu")).autocast():
            low = model(batch).float()
    err = (low.traj - ref.traj).norm(dim=-1).mean() / ref.traj.norm(dim=-1).mean()
    assert err < 0.05, err


@pytest.mark.parametrize("kill_at", [1, 2, 3])
def test_a_kill_at_any_checkpoint_write_keeps_best_pt(data_root, tmp_path, monkeypatch, kill_at, capsys):
    """Killed at the k-th checkpoint write (best.pt and last.pt of epoch 1, then of epoch 2), then
    resumed: both files exist at the end and best.pt holds the epoch of lowest validation score."""
    from ffinet_pyg import train
    from ffinet_pyg.checkpoint import save_checkpoint

    calls = {"n": 0}

    def dying(path, **kwargs):
        calls["n"] += 1
        if calls["n"] == kill_at:
            raise KeyboardInterrupt(f"killed before writing {path}")
        save_checkpoint(path, **kwargs)
    monkeypatch.setattr(train, "save_checkpoint", dying)
    run = tmp_path / "run"
    argv = ["--data-root", str(data_root), "--out", str(run), "--epochs", "2", *SMALL]
    with pytest.raises(KeyboardInterrupt):
        train.main(argv)
    if (run / "last.pt").exists():
        assert train.main(argv + ["--resume"]) == 0
    else:                                   # killed before the first last.pt: nothing to resume
        assert train.main(argv) == 0
    out = capsys.readouterr().out
    assert (run / "best.pt").is_file() and (run / "last.pt").is_file()
    assert f"done: checkpoints {run / 'best.pt'} and {run / 'last.pt'}" in out
    rows = read_csv(run / "metrics.csv")
    best_epoch = min(rows, key=lambda r: float(r["val_brier_minFDE_k6"]))["epoch"]
    assert load_checkpoint(run / "best.pt")["epoch"] == int(best_epoch)


@pytest.mark.parametrize("argv, message", [
    (["--epochs", "0"], "epochs must be at least 1"),
    (["--epochs", "-1"], "epochs must be at least 1"),
    (["--batch-size", "0"], "batch_size must be at least 1"),
    (["--batch-size", "-2"], "batch_size must be at least 1"),
    (["--hidden", "-4"], "hidden must be at least 1"),
    (["--lr", "nan"], "'lr' must be a finite number"),
    (["--lr", "-1"], "lr must be a positive number"),
    (["--radius-a2a", "inf"], "'radius_a2a' must be a finite number"),
    (["--threads", "0"], "--threads must be at least 1"),
    (["--device", "nonsense"], "is not a device name"),
    (["--device", "cuda:0"], "CUDA is not available"),
])
def test_bad_values_answer_one_line_before_any_work(data_root, tmp_path, capsys, argv, message):
    from ffinet_pyg import train

    if "cuda" in argv[-1] and torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    run = tmp_path / "run"
    assert train.main(["--data-root", str(data_root), "--out", str(run), *SMALL, *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and "Traceback" not in err
    assert not (run / "last.pt").exists()


def test_bad_config_files_and_output_paths(data_root, tmp_path, capsys):
    from ffinet_pyg import evaluate, predict, train

    cases = {"missing.json": None, "notjson.json": "{hidden: 3", "unknown.json": '{"hiden": 3}',
             "type.json": '{"hidden": "sixteen"}', "list.json": "[1, 2]"}
    expect = {"missing.json": "config file not found", "notjson.json": "not a JSON config",
              "unknown.json": "unknown config keys ['hiden']", "type.json": "'hidden' must be an integer",
              "list.json": "JSON object"}
    for name, text in cases.items():
        if text is not None:
            (tmp_path / name).write_text(text)
        code = train.main(["--data-root", str(data_root), "--out", str(tmp_path / "r"), "--config", str(tmp_path / name)])
        err = capsys.readouterr().err
        assert code == 2 and expect[name] in err and str(tmp_path / name) in err, (name, err)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    assert train.main(["--data-root", str(data_root), "--out", str(a_file), *SMALL]) == 2
    assert "is a file; a folder is expected" in capsys.readouterr().err
    assert evaluate.main(["--data-root", str(data_root), "--baseline", "constant-velocity", "--out", str(tmp_path)]) == 2
    assert "is a folder; a file name is expected" in capsys.readouterr().err
    assert predict.main(["--data-root", str(data_root), "--checkpoint", str(a_file), "--out", str(a_file)]) == 2
    assert "is a file; a folder is expected" in capsys.readouterr().err
    assert evaluate.main(["--data-root", str(data_root), "--baseline", "constant-velocity", "--cache", str(a_file)]) == 2
    assert "--cache" in capsys.readouterr().err
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if not os.access(locked, os.W_OK):        # root may write anywhere: then nothing to check
            assert evaluate.main(["--data-root", str(data_root), "--baseline", "constant-velocity",
                                  "--out", str(locked / "m.json")]) == 2
            assert "no permission to write" in capsys.readouterr().err
    finally:
        locked.chmod(0o700)


def test_corrupt_scene_read_in_a_loader_worker_names_the_file(data_root, tmp_path):
    """A cached scene that safe loading refuses (its error is many lines long), read in a DataLoader
    worker process: the one-line message still names the file."""
    import collections
    import shutil

    root = tmp_path / "root"
    shutil.copytree(data_root / "train", root / "train", symlinks=True)
    cache = tmp_path / "cache"
    assert run_module("ffinet_pyg.preprocess", root, "--split", "train", "--cache", cache,
                      "--no-progress").returncode == 0
    victim = next(cache.glob("train-*/train-002.pt"))
    torch.save({"version": 2, "record": collections.OrderedDict(a=collections.Counter("x"))}, victim)
    res = run_module("ffinet_pyg.train", "--data-root", root, "--cache", cache, "--out", tmp_path / "r",
                     "--epochs", 1, "--workers", 1, *SMALL)
    assert res.returncode == 1, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert str(victim) in last and "corrupt cached scene" in last, res.stderr


def test_results_say_what_they_cover(data_root, tmp_path, sample_dir):
    """evaluate / predict name the scenes that failed preprocessing, refuse a split with nothing to
    score, and warn when two folders carry one scenario_id."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from ffinet_pyg.data.synthetic import write_synthetic_scenario

    root = tmp_path / "root"
    (root / "val").mkdir(parents=True)
    for i in range(2):
        write_synthetic_scenario(root / "val", f"ok-{i}", seed=i, num_agents=8, num_roads=2, segments_per_lane=4)
    (root / "val" / "broken").mkdir()
    res = run_module("ffinet_pyg.evaluate", "--data-root", root, "--split", "val", "--baseline",
                     "constant-velocity", "--out", tmp_path / "m.json")
    assert res.returncode == 0, res.stderr
    assert "2 of 3 scenes" in res.stdout and "1 failed preprocessing" in res.stdout and "broken" in res.stdout
    assert json.loads((tmp_path / "m.json").read_text())["scenes_failed"].keys() == {"broken"}

    (root / "test").mkdir()
    d = write_synthetic_scenario(root / "test", "future-less", seed=5, num_agents=8, num_roads=2, segments_per_lane=4)
    p = d / "scenario_future-less.parquet"
    t = pq.read_table(p)
    pq.write_table(t.filter(pc.less(t.column("timestep"), 50)), p)
    res = run_module("ffinet_pyg.evaluate", "--data-root", root, "--split", "test", "--baseline",
                     "constant-velocity", "--out", tmp_path / "t.json")
    assert res.returncode == 2 and "nothing to score" in res.stderr and not (tmp_path / "t.json").exists()

    run = tmp_path / "run"
    assert run_module("ffinet_pyg.train", "--data-root", data_root, "--out", run, "--epochs", 1,
                      *SMALL).returncode == 0
    (root / "dup").mkdir()
    for name in ("copy-a", "copy-b"):
        (root / "dup" / name).symlink_to(sample_dir)
    res = run_module("ffinet_pyg.predict", "--data-root", root, "--split", "dup", "--checkpoint", run / "last.pt",
                     "--out", tmp_path / "sub")
    assert res.returncode == 0, res.stderr
    assert "appear in more than one scenario folder" in res.stdout and "2 of 2 scenes" in res.stdout


def test_fused_adam_takes_the_plain_adam_steps_and_its_state():
    """train's optimizer is torch's fused Adam on CPU: the same updates as plain Adam (to float
    rounding), and a checkpoint written by plain Adam (runs before it) resumes into it."""
    from ffinet_pyg import FFINetConfig
    from ffinet_pyg.train import make_optimizer

    torch.manual_seed(0)
    cfg = FFINetConfig(hidden=8)
    plain_model, fused_model = torch.nn.Linear(5, 3), torch.nn.Linear(5, 3)
    fused_model.load_state_dict(plain_model.state_dict())
    plain = torch.optim.Adam(plain_model.parameters(), lr=cfg.lr)
    fused = make_optimizer(fused_model, cfg)
    assert fused.defaults["fused"] is True
    x = torch.randn(16, 5)
    for step in range(6):
        for model, opt in ((plain_model, plain), (fused_model, fused)):
            opt.zero_grad()
            model(x).square().sum().backward()
            opt.step()
        if step == 2:                                   # resume the fused run from plain Adam's state
            fused = make_optimizer(fused_model, cfg)
            fused.load_state_dict(plain.state_dict())
    for a, b in zip(plain_model.parameters(), fused_model.parameters()):
        torch.testing.assert_close(a, b, atol=2e-5, rtol=1e-4)        # lr 1e-3: 2 % of one step


@pytest.mark.slow
def test_gpu_check_runs_its_whole_check_on_cpu(tmp_path):
    """benchmarks/gpu_check.py gets one short call where a GPU is lent: its --device cpu dry run
    (synthetic AV2-size scene, float32 and bf16) goes through every step and writes its JSON."""
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu_check.py"
    out = tmp_path / "gpu_check.json"
    res = subprocess.run([sys.executable, str(script), "--device", "cpu", "--batch", "1", "--steps", "1", "--hidden", "16",
                          "--amp", "off", "bf16", "--data", str(tmp_path / "none"), "--out", str(out)],
                         capture_output=True, text=True, timeout=600,
                         env=dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore"))
    assert res.returncode == 0, res.stderr[-3000:]
    report = json.loads(out.read_text())
    assert report["device_type"] == "cpu" and [r["amp"] for r in report["results"]] == ["off", "bf16"]
    for r in report["results"]:
        assert r["scenes_per_s"] > 0 and np.isfinite(r["loss"]) and r["inference_forward_ms"] > 0
        assert {"trajectory_encoder", "observation", "predictor"} <= set(r["module_ms"])


def test_graphs_kept_in_memory_train_the_same_run(data_root, tmp_path):
    """``--keep-in-memory on`` (graphs built once, before the first epoch) and ``off`` (rebuilt from
    the cache every epoch) give the same losses, step for step: the same steps, scenes and rates,
    every loss term within float32 rounding grown by a few steps (1e-3 relative): the two processes'
    buffers differ, and CPU matrix kernels may round a last bit differently with them (1 ulp at the
    first step with the score head's offsets from the initial prediction, 1e-5 after one Adam step on
    an AVX-512 host), where a wrong anchor or graph is off by percents."""
    runs = {}
    for keep in ("on", "off"):
        run = tmp_path / keep
        res = run_module("ffinet_pyg.train", "--data-root", data_root, "--out", run, "--epochs", 2, *SMALL,
                         "--keep-in-memory", keep, "--workers", 0)
        assert res.returncode == 0, res.stderr
        runs[keep] = read_csv(run / "steps.csv")
    assert len(runs["on"]) == len(runs["off"]) >= 4
    for a, b in zip(runs["on"], runs["off"]):
        assert a.keys() == b.keys()
        for k in a:
            if k in ("epoch", "step", "scenes", "lr"):
                assert a[k] == b[k], (k, a, b)
            else:
                assert float(a[k]) == pytest.approx(float(b[k]), rel=1e-3, abs=1e-5), (k, a, b)


def test_min_epochs_makes_every_epoch_the_planned_number_of_batches(data_root, tmp_path, monkeypatch):
    """--min-epochs under --time-limit: once the first epoch's probe has sized the epochs (here forced
    to 6 batches of the 8; the probe is 5), every epoch trains exactly that many, validates, and the run records it;
    without --min-epochs the same run trains whole epochs."""
    from ffinet_pyg import train

    monkeypatch.setattr(train, "epoch_batches", lambda *a, **k: 6)
    args = ["--data-root", data_root, "--epochs", 3, "--hidden", "32", "--batch-size", 1, "--no-progress",
            "--time-limit", 1e6]
    res = run_module("ffinet_pyg.train", *args, "--out", tmp_path / "short", "--min-epochs", 3)
    assert res.returncode == 0, res.stderr
    assert "each epoch is 6 batches of a fresh shuffle" in res.stdout
    steps = read_csv(tmp_path / "short" / "steps.csv")
    assert [int(r["epoch"]) for r in steps] == [1] * 6 + [2] * 6 + [3] * 6
    rows = read_csv(tmp_path / "short" / "metrics.csv")
    assert [int(float(r["train_scenes"])) for r in rows] == [6, 6, 6] and all(r["val_minFDE_k6"] for r in rows)
    summary = json.loads((tmp_path / "short" / "summary.json").read_text())
    assert (summary["epoch_batches"], summary["epoch_batches_full"]) == (6, 8)
    assert load_checkpoint(tmp_path / "short" / "last.pt")["extra"]["epoch_batches"] == 6

    res = run_module("ffinet_pyg.train", *args, "--out", tmp_path / "whole")
    assert res.returncode == 0, res.stderr
    assert len(read_csv(tmp_path / "whole" / "steps.csv")) == 24


def test_min_epochs_decays_no_epoch_it_still_owes(data_root, tmp_path, monkeypatch):
    """Under --time-limit the budget decays the epoch after which another might not fit; the epochs
    --min-epochs still owes were sized to fit, so none of them is made that last epoch. Here the budget
    says "last" before every epoch it can judge (as its 15 % margin once did on a slow CPU, decaying the
    second of three): with --min-epochs 3 the third epoch is the first decayed one, and those after it
    stay decayed; without, the second."""
    from ffinet_pyg import train

    monkeypatch.setattr(train, "budget_plan", lambda limit, elapsed, seconds, margin=0.15: (False, bool(seconds)))
    args = ["--data-root", data_root, "--epochs", 4, *SMALL, "--time-limit", 1e6]
    lrs = {}
    for m in (3, 1):
        res = run_module("ffinet_pyg.train", *args, "--out", tmp_path / f"m{m}", "--min-epochs", m)
        assert res.returncode == 0, res.stderr
        lrs[m] = [float(r["lr"]) for r in read_csv(tmp_path / f"m{m}" / "metrics.csv")]
    assert lrs[3] == [1e-3, 1e-3, 1e-4, 1e-4]
    assert lrs[1] == [1e-3, 1e-4, 1e-4, 1e-4]


@pytest.mark.parametrize("rate", [0.2, 0.0])
def test_training_cuts_young_tracks_and_validation_never_does(data_root, tmp_path, monkeypatch, rate):
    """``young_track_rate`` reaches the training steps (the default cuts agents in every epoch) and
    nothing else: validation batches keep their histories."""
    from ffinet_pyg import augment, train

    cut, seen = [], []
    real = augment.cut_histories

    def counting(batch, cfg):
        n = real(batch, cfg)
        cut.append(n)
        return n

    real_forward = train.FFINet.forward

    def watching(self, data):
        if not self.training:
            seen.append(int(data["agent"].x_mask.sum()))
        return real_forward(self, data)

    monkeypatch.setattr(train, "cut_histories", counting)
    monkeypatch.setattr(train.FFINet, "forward", watching)
    run = tmp_path / "run"
    code = train.main(["--data-root", str(data_root), "--out", str(run), "--epochs", "2", *SMALL,
                       "--young-track-rate", str(rate)])
    assert code == 0
    assert len(cut) == 4                                   # 2 epochs of 2 batches
    assert (sum(cut) > 0) == (rate > 0)
    # validation after each of the 2 epochs sees the same val split with the same observed steps
    # (a random cut would differ between them)
    assert len(seen) >= 2 and len(seen) % 2 == 0 and seen[:len(seen) // 2] == seen[len(seen) // 2:]


def test_short_run_batch_size_splits_the_batches_of_shrunk_epochs_only(data_root, tmp_path, monkeypatch):
    """``short_run_batch_size``: once --min-epochs has shrunk the epochs (here forced to 1 batch of 4
    scenes from the second epoch on), every loaded batch trains as steps of at most 2 scenes; the
    first epoch, whole, trains a step a batch. The epochs' batches and scenes stay the loader's."""
    from ffinet_pyg import train

    monkeypatch.setattr(train, "epoch_batches", lambda *a, **k: 1)
    run = tmp_path / "run"
    res = run_module("ffinet_pyg.train", "--data-root", data_root, "--epochs", 3, "--hidden", "32",
                     "--batch-size", 4, "--short-run-batch-size", 2, "--no-progress", "--time-limit", 1e6,
                     "--min-epochs", 3, "--out", run)
    assert res.returncode == 0, res.stderr
    steps = read_csv(run / "steps.csv")
    assert [(int(r["epoch"]), int(r["scenes"])) for r in steps] == [(1, 4), (1, 4), (2, 2), (2, 2), (3, 2), (3, 2)]
    assert [int(r["step"]) for r in steps] == list(range(1, 7))
    rows = read_csv(run / "metrics.csv")
    assert [(int(float(r["train_batches"])), int(float(r["train_scenes"]))) for r in rows] == [(2, 8), (1, 4), (1, 4)]
    assert [int(r["step"]) for r in rows] == [2, 4, 6]


def test_first_epoch_is_sized_again_once_its_batches_split(tmp_path, monkeypatch):
    """The first epoch's probe shrinks the epochs at the rate of whole-batch steps; once batches split
    (``short_run_batch_size``) the next probe sizes them again at the split batches' own rate, so the
    first epoch too ends where the new size says. Here (20 batches of 2 scenes, a probe every 5) the
    sizing is forced to 18 batches, then 12: the first epoch trains 5 whole batches and 7 split ones."""
    from ffinet_pyg import train
    from ffinet_pyg.data.synthetic import write_synthetic_scenario

    root = tmp_path / "data"
    for split, n in (("train", 40), ("val", 2)):
        (root / split).mkdir(parents=True)
        for i in range(n):
            write_synthetic_scenario(root / split, f"{split}-{i:03d}", seed=i, num_agents=4, num_roads=1,
                                     segments_per_lane=3)
    sizes, calls = iter([18, 12]), []

    def planned(epochs, remaining, per_batch, full, val):
        calls.append(per_batch)
        return next(sizes, 12)

    monkeypatch.setattr(train, "epoch_batches", planned)
    run = tmp_path / "run"
    res = run_module("ffinet_pyg.train", "--data-root", root, "--epochs", 2, "--hidden", "32",
                     "--batch-size", 2, "--short-run-batch-size", 1, "--no-progress", "--time-limit", 1e6,
                     "--min-epochs", 2, "--out", run)
    assert res.returncode == 0, res.stderr
    assert "each epoch is 18 batches" in res.stdout and "each epoch is 12 batches" in res.stdout
    assert res.stdout.count("would not fit") == 1 and "re-sized: each epoch is 12 batches" in res.stdout
    rows = read_csv(run / "metrics.csv")
    assert [int(float(r["train_batches"])) for r in rows] == [12, 12]
    steps = read_csv(run / "steps.csv")
    assert [int(r["scenes"]) for r in steps if r["epoch"] == "1"] == [2] * 5 + [1] * 14
    assert len(calls) >= 2 and all(c > 0 for c in calls)
