"""Real scenes re-cut at earlier current steps: the same tracks, moved back in time, read by av2."""

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ffinet_pyg.data import find_scenario_files, read_map, read_scenario
from ffinet_pyg.data.av2_reader import FOCAL_TRACK, SCORED_TRACK, UNSCORED_TRACK
from ffinet_pyg.data.errors import SceneError
from ffinet_pyg.data.recut import recut_scenario, recut_table
from ffinet_pyg.recut import main as recut_main


def _scene_with_scored(real_roots):
    """A shared real scenario folder that holds a scored track (or skip)."""
    for root in real_roots:
        for folder in sorted(p for p in root.iterdir() if p.is_dir()):
            if (read_scenario(find_scenario_files(folder)[0]).category == SCORED_TRACK).any():
                return folder
    pytest.skip("no shared real scenario with a scored track")


@pytest.mark.parametrize("c", [19, 29, 49])
def test_recut_moves_every_track_back(sample_dir, tmp_path, c):
    src = read_scenario(find_scenario_files(sample_dir)[0])
    (out,) = recut_scenario(sample_dir, tmp_path, [c])
    assert out.name == f"{src.scenario_id}-c{c:02d}"
    parquet, map_json = find_scenario_files(out)
    cut = read_scenario(parquet)
    assert cut.scenario_id == out.name and cut.focal_track_id == src.focal_track_id and cut.city == src.city
    assert cut.num_steps == 110
    shift = 49 - c                                    # new step t is the source's step t - shift
    # every track of the source with a row in the window, and no other
    inside = src.valid[:, :110 - shift].any(1)
    assert cut.track_id.tolist() == src.track_id[inside].tolist()
    s = np.flatnonzero(inside)
    assert not cut.valid[:, :shift].any()
    np.testing.assert_array_equal(cut.valid[:, shift:], src.valid[s, :110 - shift])
    np.testing.assert_array_equal(cut.position[:, shift:], src.position[s, :110 - shift])
    np.testing.assert_array_equal(cut.heading[:, shift:], src.heading[s, :110 - shift])
    np.testing.assert_array_equal(cut.velocity[:, shift:], src.velocity[s, :110 - shift])
    np.testing.assert_array_equal(cut.object_type, src.object_type[s])
    assert cut.category[cut.track_id == src.focal_track_id].tolist() == [FOCAL_TRACK]
    # the map is the source's
    assert read_map(map_json).lane_id.tolist() == read_map(find_scenario_files(sample_dir)[1]).lane_id.tolist()


def test_recut_is_read_by_av2(sample_dir, tmp_path):
    from av2.datasets.motion_forecasting.scenario_serialization import load_argoverse_scenario_parquet

    ref = load_argoverse_scenario_parquet(find_scenario_files(sample_dir)[0])
    (out,) = recut_scenario(sample_dir, tmp_path, [29])
    scen = load_argoverse_scenario_parquet(find_scenario_files(out)[0])
    assert scen.scenario_id == f"{ref.scenario_id}-c29" and scen.focal_track_id == ref.focal_track_id
    # timestamps 20 steps earlier, still 0.1 s apart
    np.testing.assert_allclose(np.diff(scen.timestamps_ns), 1e8, rtol=1e-9)
    assert scen.timestamps_ns[20] == pytest.approx(ref.timestamps_ns[0], rel=1e-12)
    for track in scen.tracks:
        steps = np.array([s.timestep for s in track.object_states])
        assert steps.min() >= 20 and steps.max() <= 109
        assert [s.observed for s in track.object_states] == (steps < 50).tolist()


def test_the_source_window_is_the_source(sample_dir, tmp_path):
    """Re-cut at 49 the table is the source's, but for the scenario id."""
    src = pq.read_table(find_scenario_files(sample_dir)[0])
    cut = recut_table(src, 49)
    assert cut.column_names == src.column_names
    for name in src.column_names:
        if name != "scenario_id":
            assert cut.column(name).equals(src.column(name)), name


def test_scored_tracks_without_the_whole_window_are_unscored(real_roots, tmp_path):
    folder = _scene_with_scored(real_roots)
    table = pq.read_table(find_scenario_files(folder)[0])
    track = np.asarray(table.column("track_id").to_pylist())
    cat = table.column("object_category").to_numpy()
    step = table.column("timestep").to_numpy()
    scored = sorted(set(track[cat == SCORED_TRACK]))
    tid = scored[0]
    # the scored track loses one source step: a window whose current step or future holds it unscores it
    for lost, expected in ((85, {19: SCORED_TRACK, 29: UNSCORED_TRACK, 49: UNSCORED_TRACK}),
                           (25, {19: UNSCORED_TRACK, 29: SCORED_TRACK, 49: SCORED_TRACK}),
                           (29, {19: UNSCORED_TRACK, 29: UNSCORED_TRACK, 49: SCORED_TRACK})):
        gone = table.filter(pa.array(~((track == tid) & (step == lost))))
        for c, expect in expected.items():
            cut = recut_table(gone, c)
            ids = np.asarray(cut.column("track_id").to_pylist())
            cats = cut.column("object_category").to_numpy()
            assert set(cats[ids == tid].tolist()) == {expect}, (lost, c)
            for other in scored[1:]:                     # every other category is the source's
                assert set(cats[ids == other].tolist()) == {SCORED_TRACK}


def test_recut_rejects_what_it_cannot_cut(sample_dir, tmp_path):
    parquet = find_scenario_files(sample_dir)[0]
    table = pq.read_table(parquet)
    for c in (-1, 50):
        with pytest.raises(SceneError, match="outside 0..49"):
            recut_table(table, c, parquet)
    focal = table.column("focal_track_id")[0].as_py()
    track = np.asarray(table.column("track_id").to_pylist())
    step = table.column("timestep").to_numpy()
    no_focal_future = table.filter(pa.array(~((track == focal) & (step == 60))))
    with pytest.raises(SceneError, match="focal track") as err:
        recut_table(no_focal_future, 29, parquet)
    assert str(parquet) in str(err.value)
    short = table.filter(pa.array(step < 100)).set_column(
        table.column_names.index("num_timestamps"), "num_timestamps",
        pa.array(np.full(int((step < 100).sum()), 100), type=pa.int64()))
    with pytest.raises(SceneError, match="num_timestamps is 100"):
        recut_table(short, 29, parquet)


def test_recut_command(real_roots, tmp_path, capsys):
    from ffinet_pyg.data import AV2Dataset
    from ffinet_pyg.config import FFINetConfig
    from ffinet_pyg.evaluate import resolve_split

    out = tmp_path / "windows"
    scenes = [p for r in real_roots for p in r.iterdir() if p.is_dir() and p.name != "processed"]
    assert recut_main([str(r) for r in real_roots] + ["--out", str(out), "--current-steps", "29", "39",
                                                       "--no-progress"]) == 0
    assert f"{2 * len(scenes)} windows from {len(scenes)} of {len(scenes)} scenarios" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{p.name}-c{c}" for p in scenes for c in (29, 39))
    assert not list(out.glob(".*"))                                          # no temporary folder left
    # a folder there already is an error, named, unless --overwrite
    assert recut_main([str(real_roots[0]), "--out", str(out), "--current-steps", "29", "--no-progress"]) == 1
    assert "exists already" in capsys.readouterr().err
    assert recut_main([str(real_roots[0]), "--out", str(out), "--current-steps", "29", "--overwrite",
                       "--no-progress"]) == 0
    # the windows are a root every command reads
    root, split = resolve_split(str(out), "val")
    ds = AV2Dataset(root, split, config=FFINetConfig(), workers=1, progress=False)
    assert len(ds) == 2 * len(scenes)
    assert all(int((ds[i]["agent"].category == FOCAL_TRACK).sum()) == 1 for i in range(len(ds)))
    # bad input: a missing folder, a step out of range
    assert recut_main([str(tmp_path / "nothing"), "--out", str(out)]) == 2
    assert "folder not found" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        recut_main([str(real_roots[0]), "--out", str(out), "--current-steps", "55"])


def test_recut_names_a_broken_source(sample_dir, tmp_path):
    """A scenario the reader refuses is refused with the reader's message, and nothing is written."""
    src = tmp_path / "src" / sample_dir.name
    src.mkdir(parents=True)
    parquet, map_json = find_scenario_files(sample_dir)
    table = pq.read_table(parquet)
    x = table.column("position_x").to_numpy().copy()
    x[5] = np.nan
    pq.write_table(table.set_column(table.column_names.index("position_x"), "position_x", pa.array(x)),
                   src / parquet.name)
    (src / map_json.name).write_bytes(map_json.read_bytes())
    with pytest.raises(SceneError, match="non-finite positions") as err:
        recut_scenario(src, tmp_path / "out", [29])
    assert parquet.name in str(err.value)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_main_job_refuses_a_windows_root_without_scenes_before_training(tmp_path, capsys, monkeypatch):
    from ffinet_pyg import main as main_job

    monkeypatch.chdir(tmp_path)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main_job.main(["--out", str(tmp_path / "out"), "--also-eval-windows", str(empty)]) == 2
    assert "neither a scenario folder" in capsys.readouterr().err
    assert not (tmp_path / "data").exists()                  # nothing generated, nothing trained
