"""Every kind of bad input gives an error naming the file and the problem,
and the rest of the split is still processed."""

import json
from pathlib import Path

import numpy as np
import pytest

from ffinet_pyg.config import FFINetConfig
from ffinet_pyg.data import SceneError, process_scene, process_split
from ffinet_pyg.data.synthetic import synthetic_map, synthetic_tracks, write_scenario_parquet


def _write(folder, sid, cols=None, map_dict=None, seed=0):
    rng = np.random.default_rng(seed)
    map_dict = map_dict or synthetic_map(num_roads=2, segments_per_lane=4)
    cols = cols or synthetic_tracks(rng, 8, map_dict)
    d = folder / sid
    d.mkdir(parents=True)
    (d / f"log_map_archive_{sid}.json").write_text(json.dumps(map_dict))
    write_scenario_parquet(d / f"scenario_{sid}.parquet", cols, sid, "0000")
    return d


def _cols():
    m = synthetic_map(num_roads=2, segments_per_lane=4)
    return m, synthetic_tracks(np.random.default_rng(0), 8, m)


def make_missing_map(split):
    d = _write(split, "missing-map")
    (d / "log_map_archive_missing-map.json").unlink()
    return d, "log_map_archive", "not found"


def make_missing_parquet(split):
    d = _write(split, "missing-parquet")
    (d / "scenario_missing-parquet.parquet").unlink()
    return d, "scenario_missing-parquet.parquet", "not found"


def make_corrupt_parquet(split):
    d = _write(split, "corrupt-parquet")
    p = d / "scenario_corrupt-parquet.parquet"
    p.write_bytes(p.read_bytes()[:200] + b"garbage" * 10)
    return d, str(p), "cannot read parquet"


def make_corrupt_map(split):
    d = _write(split, "corrupt-map")
    p = d / "log_map_archive_corrupt-map.json"
    p.write_text(p.read_text()[:-50])
    return d, str(p), "corrupt map JSON"


def make_no_current_agent(split):
    m, cols = _cols()
    keep = [i for i, t in enumerate(cols["timestep"]) if t != 49]
    cols = {k: [v[i] for i in keep] for k, v in cols.items()}
    d = _write(split, "no-agent", cols, m)
    return d, "scenario_no-agent.parquet", "no agent is observed at the current step"


def make_nan_position(split):
    m, cols = _cols()
    cols["position_x"][30] = float("nan")
    d = _write(split, "nan-pos", cols, m)
    return d, "scenario_nan-pos.parquet", "non-finite positions"


def make_inf_position(split):
    m, cols = _cols()
    cols["position_y"][5] = float("inf")
    d = _write(split, "inf-pos", cols, m)
    return d, "scenario_inf-pos.parquet", "non-finite positions"


def make_short_lane(split):
    m, cols = _cols()
    lane = next(iter(m["lane_segments"].values()))
    lane["left_lane_boundary"] = lane["left_lane_boundary"][:1]
    d = _write(split, "short-lane", cols, m)
    return d, "log_map_archive_short-lane.json", f"lane {lane['id']}: left_lane_boundary has 1 point(s)"


def make_unknown_type(split):
    m, cols = _cols()
    cols["object_type"] = ["spaceship" if i < 110 else t for i, t in enumerate(cols["object_type"])]
    d = _write(split, "unknown-type", cols, m)
    return d, "scenario_unknown-type.parquet", "unknown object type(s) ['spaceship']"


def _rewrite(d, sid, change):
    """Rewrite a scenario parquet with ``change(table) -> table`` (pyarrow)."""
    import pyarrow.parquet as pq

    p = d / f"scenario_{sid}.parquet"
    pq.write_table(change(pq.read_table(p)), p)
    return p


def _set_column(table, name, array):
    return table.set_column(table.schema.get_field_index(name), name, array)


def make_huge_num_timestamps(split):
    import pyarrow as pa

    d = _write(split, "huge-steps")
    _rewrite(d, "huge-steps", lambda t: _set_column(t, "num_timestamps", pa.array([100_000_000] * t.num_rows, pa.int64())))
    return d, "scenario_huge-steps.parquet", "num_timestamps is 100000000"


def make_far_position(split):
    m, cols = _cols()
    cols["position_x"][7] = 1e20
    d = _write(split, "far-pos", cols, m)
    return d, "scenario_far-pos.parquet", "positions beyond 1e+06 m"


def make_far_map(split):
    m, cols = _cols()
    lane = next(iter(m["lane_segments"].values()))
    lane["left_lane_boundary"][0]["x"] = 3e9
    d = _write(split, "far-map", cols, m)
    return d, "log_map_archive_far-map.json", "coordinates beyond 1e+06 m"


def make_string_positions(split):
    import pyarrow as pa

    d = _write(split, "str-pos")
    _rewrite(d, "str-pos", lambda t: _set_column(t, "position_x", pa.array([str(v) for v in t.column("position_x").to_pylist()])))
    return d, "scenario_str-pos.parquet", "column 'position_x' holds string"


def make_float_timestep(split):
    import pyarrow as pa

    d = _write(split, "float-step")
    _rewrite(d, "float-step", lambda t: _set_column(t, "timestep", pa.array(t.column("timestep").to_numpy().astype(float))))
    return d, "scenario_float-step.parquet", "column 'timestep' holds double"


def make_two_parquets(split):
    d = _write(split, "two-parquets")
    src = d / "scenario_two-parquets.parquet"
    for name in ("scenario_a.parquet", "scenario_b.parquet"):
        (d / name).write_bytes(src.read_bytes())
    src.unlink()
    return d, "two-parquets", "ambiguous: 2 scenario_*.parquet files"


BAD = [make_missing_map, make_missing_parquet, make_corrupt_parquet, make_corrupt_map,
       make_no_current_agent, make_nan_position, make_inf_position, make_short_lane, make_unknown_type,
       make_huge_num_timestamps, make_far_position, make_far_map, make_string_positions, make_float_timestep,
       make_two_parquets]


@pytest.mark.parametrize("maker", BAD, ids=lambda f: f.__name__[5:])
def test_each_bad_input_names_file_and_problem(tmp_path, maker):
    folder, file_part, problem = maker(tmp_path)
    with pytest.raises(SceneError) as info:
        process_scene(folder, FFINetConfig())
    msg = str(info.value)
    assert file_part in msg and problem in msg, msg


def test_bad_scenes_do_not_stop_the_rest(tmp_path, capsys, monkeypatch):
    from ffinet_pyg.data import dataset

    monkeypatch.setattr(dataset, "MIN_SCENES_PER_WORKER", 1)   # use the worker pool
    split = tmp_path / "raw" / "val"
    expected = {}
    for maker in BAD:
        folder, file_part, problem = maker(split)
        expected[folder.name] = problem
    for i in range(2):
        _write(split, f"good-{i}", seed=i)
    out = tmp_path / "cache"
    summary = process_split(split, out, FFINetConfig(), workers=2, progress=False)
    assert summary.processed == 2 and not summary.ok and summary.workers == 2
    assert set(summary.failed) == set(expected)
    for sid, problem in expected.items():
        assert problem in summary.failed[sid]
    report = summary.report()
    assert all(sid in report for sid in expected)
    assert sorted(p.stem for p in out.glob("*.pt")) == ["good-0", "good-1"]

    # the command line says the same and exits non-zero
    from ffinet_pyg.preprocess import main

    code = main([str(tmp_path / "raw"), "--split", "val", "--cache", str(tmp_path / "cache2"),
                 "--workers", "1", "--no-progress"])
    text = capsys.readouterr().out
    assert code == 1
    assert f"{len(BAD)} failed" in text and all(sid in text for sid in expected)
    assert main([str(tmp_path / "nowhere"), "--split", "val", "--no-progress"]) == 2


UNWRITABLE_SCRIPT = r"""
import contextlib, io, os, sys
from ffinet_pyg import evaluate, predict, preprocess, train, visualize
locked, data, ro_root = sys.argv[1:4]
ckpt = os.path.join(locked, "missing.pt")
cases = {
    "evaluate": (evaluate.main, ["--data-root", data, "--baseline", "constant-velocity", "--out", f"{locked}/m.json"]),
    "predict": (predict.main, ["--data-root", data, "--checkpoint", ckpt, "--out", f"{locked}/sub"]),
    "visualize": (visualize.main, ["--data-root", data, "--checkpoint", ckpt, "--out", f"{locked}/figs"]),
    "train": (train.main, ["--data-root", data, "--out", f"{locked}/run", "--epochs", "1"]),
    "preprocess": (preprocess.main, [ro_root, "--split", "val", "--no-progress"]),
}
for name, (fn, argv) in cases.items():
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = fn(argv)
        except SystemExit as exc:
            code = exc.code
        except BaseException as exc:
            code = f"raised {type(exc).__name__}"
    print(name, code, (err.getvalue().strip().splitlines() or [""])[-1], sep="\t")
"""


def test_unwritable_places_are_one_error_line_for_an_ordinary_user(tmp_path, sample_dir):
    """Run without the power to write anywhere (an ordinary user; as root, the same process with
    its permission-override capabilities dropped): every command told to write where it cannot
    says so in one line, exit 2, before the work, and preprocess of a read-only root whose fallback
    cache place is unwritable too says where to put the cache."""
    import os
    import shutil
    import subprocess
    import sys
    import tempfile

    if os.geteuid() == 0:
        setpriv = shutil.which("setpriv")
        if setpriv is None:
            pytest.skip("running as root without setpriv: cannot drop the permission override")
        prefix = [setpriv, "--inh-caps=-dac_override,-dac_read_search",
                  "--bounding-set=-dac_override,-dac_read_search"]
    else:
        prefix = []
    base = Path(tempfile.mkdtemp(prefix="ffinet-unwritable-"))
    try:
        locked = base / "locked"
        locked.mkdir()
        ro_root = base / "ro-root"
        (ro_root / "val").mkdir(parents=True)
        (ro_root / "val" / sample_dir.name).symlink_to(sample_dir)
        script = base / "script.py"
        script.write_text(UNWRITABLE_SCRIPT)
        for folder in (locked, ro_root / "val", ro_root):
            folder.chmod(0o555)
        env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore", FFINET_CACHE=str(locked / "cache"))
        res = subprocess.run(prefix + [sys.executable, str(script), str(locked), str(sample_dir.parent), str(ro_root)],
                             capture_output=True, text=True, env=env, timeout=300)
        assert res.returncode == 0, res.stderr[-3000:]
        rows = {line.split("\t")[0]: line.split("\t")[1:] for line in res.stdout.strip().splitlines()}
        assert set(rows) == {"evaluate", "predict", "visualize", "train", "preprocess"}, res.stdout
        for name, (code, last) in rows.items():
            assert code == "2", (name, code, last)
            assert last.startswith("error: ") and "Traceback" not in last, (name, last)
            assert "cannot write" in last, (name, last)
        assert "FFINET_CACHE" in rows["preprocess"][1] and str(locked) in rows["preprocess"][1]
    finally:
        for p in [base, *base.rglob("*")]:
            if p.is_dir() and not p.is_symlink():
                p.chmod(0o755)
        shutil.rmtree(base, ignore_errors=True)
