"""benchmarks/main_job_rows.py: mean and spread over seeds, and runs carried over from an earlier table."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "main_job_rows.py"


def fake_run(root: Path, name: str, seed: int, k6: float, k1: float) -> str:
    run = root / name
    (run / "run").mkdir(parents=True)
    (run / "metrics.json").write_text(json.dumps({"minFDE_k6": k6, "minFDE_k1": k1, "brier_minFDE_k6": k6 + 0.3,
                                                  "avgMinFDE": k6 + 1.0, "roughness_k1": 3.0,
                                                  "config": {"seed": seed}}))
    (run / "run" / "metrics.csv").write_text("epoch,val_minFDE_k6\n1,4.0\n2,3.5\n")
    return str(run)


def call(*args: str):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True)


def test_rows_keep_earlier_runs_and_replace_a_rerun(tmp_path):
    a = fake_run(tmp_path, "full-s0", 0, 3.0, 6.0)
    b = fake_run(tmp_path, "full-s1", 1, 3.4, 6.6)
    base = fake_run(tmp_path, "base-s0", 0, 2.8, 7.0)
    first = tmp_path / "t1.json"
    r = call("--run", f"full={a}", "--run", f"full={b}", "--run", f"base={base}", "--out", str(first))
    assert r.returncode == 0, r.stderr
    rows = json.loads(first.read_text())["rows"]
    assert rows["full"]["mean"]["holdout minFDE_k6"]["mean"] == np.mean([3.0, 3.4])
    assert abs(rows["full"]["mean"]["holdout minFDE_k6"]["std"] - np.std([3.0, 3.4], ddof=1)) < 1e-12
    # the folders of the first call are gone; a third seed joins the table with --keep, and one run is dropped
    c = fake_run(tmp_path, "full-s2", 2, 3.8, 7.2)
    second = tmp_path / "t2.json"
    r = call("--keep", str(first), "--drop", b, "--run", f"full={c}", "--out", str(second))
    assert r.returncode == 0, r.stderr
    rows = json.loads(second.read_text())["rows"]
    assert [x["seed"] for x in rows["full"]["runs"]] == [0, 2]
    assert rows["full"]["mean"]["holdout minFDE_k1"]["mean"] == np.mean([6.0, 7.2])
    assert rows["base"]["mean"]["holdout minFDE_k6"]["n"] == 1
    # a run given again replaces its earlier record instead of counting twice
    Path(a, "metrics.json").write_text(json.dumps({"minFDE_k6": 2.0, "minFDE_k1": 5.0, "config": {"seed": 0}}))
    r = call("--keep", str(second), "--run", f"full={a}", "--out", str(second))
    assert r.returncode == 0, r.stderr
    full = json.loads(second.read_text())["rows"]["full"]
    assert sorted(x["holdout minFDE_k6"] for x in full["runs"]) == [2.0, 3.8]


def test_rows_refuse_a_file_that_is_no_table(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2]")
    r = call("--keep", str(bad))
    assert r.returncode == 2 and "bad.json" in r.stderr
    r = call()
    assert r.returncode == 2 and "no runs" in r.stderr


def test_an_also_eval_root_named_holdout_never_replaces_the_runs_own(tmp_path):
    a = fake_run(tmp_path, "full-s0", 0, 3.0, 6.0)
    (Path(a) / "also_eval").mkdir()
    for i, (stem, k6) in enumerate([("av2", 1.5), ("holdout", 9.0), ("holdout", 8.0)]):
        Path(a, "also_eval", f"{i:02d}-{stem}.json").write_text(json.dumps({"minFDE_k6": k6, "minFDE_k1": k6 + 1}))
    out = tmp_path / "t.json"
    r = call("--run", f"full={a}", "--out", str(out))
    assert r.returncode == 0, r.stderr
    run = json.loads(out.read_text())["rows"]["full"]["runs"][0]
    assert run["holdout minFDE_k6"] == 3.0 and run["av2 minFDE_k6"] == 1.5
    assert run["01-holdout minFDE_k6"] == 9.0 and run["02-holdout minFDE_k6"] == 8.0
