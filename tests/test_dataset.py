"""AV2Dataset: cache, resume, atomic writes, weights_only loading, batching."""

import os

import pytest
import torch
from torch_geometric.data import HeteroData
from torch_geometric.loader import DataLoader

from ffinet_pyg.config import FFINetConfig
from ffinet_pyg.data import AV2Dataset, SceneError, load_scene, process_scene
from ffinet_pyg.data import dataset as dataset_mod


def test_dataset_processes_once_and_loads_safely(synthetic_root):
    ds = AV2Dataset(synthetic_root, "train", workers=2, progress=False)
    assert len(ds) == 3 and ds.summary.processed == 3
    assert ds.scenario_ids == ["syn-000", "syn-001", "syn-002"]
    data = ds[1]
    assert isinstance(data, HeteroData) and data.scenario_id == "syn-001"
    assert set(data.node_types) == {"agent", "lane"}
    assert {et[1] for et in data.edge_types} >= {"a2l", "l2a", "a2a", "l2l", "nearest"}
    assert len(data["agent"].track_id) == data["agent"].num_nodes
    # the cache is a plain dict of tensors: weights_only loading works
    raw = torch.load(ds.cache_dir / "syn-001.pt", weights_only=True)
    assert isinstance(raw, dict)
    ref = process_scene(synthetic_root / "train" / "syn-001", FFINetConfig())
    for key in ("pos", "x", "y", "heading"):
        assert torch.equal(data["agent"][key], ref["agent"][key])
    # a second dataset reads the index and processes nothing
    again = AV2Dataset(synthetic_root, "train", progress=False)
    assert again.summary is None and len(again) == 3


def test_other_config_gets_its_own_cache(synthetic_root):
    a = AV2Dataset(synthetic_root, "train", progress=False)
    b = AV2Dataset(synthetic_root, "train", config=FFINetConfig(radius_a2a=50.0), progress=False)
    assert a.cache_dir != b.cache_dir
    assert b[0]["agent", "a2a", "agent"].rel_pos.norm(dim=-1).max() < 50.0


def test_resume_skips_finished_scenes(synthetic_root):
    ds = AV2Dataset(synthetic_root, "train", progress=False)
    (ds.cache_dir / "syn-002.pt").unlink()
    (ds.cache_dir / "index.json").unlink()
    mtime = os.path.getmtime(ds.cache_dir / "syn-000.pt")
    again = AV2Dataset(synthetic_root, "train", progress=False)
    assert again.summary.processed == 1 and again.summary.skipped == 2
    assert os.path.getmtime(ds.cache_dir / "syn-000.pt") == mtime
    assert len(again) == 3


def _write(root, name, seed):
    from ffinet_pyg.data.synthetic import write_synthetic_scenario

    write_synthetic_scenario(root / "train", name, seed=seed, num_agents=12, num_roads=3, segments_per_lane=5)


def test_cache_follows_the_raw_split(synthetic_root):
    """Scenes removed from, added to or rewritten in the raw split since it was cached: the
    dataset serves the split as it is now (a count-only check served removed scenes from the
    cache, and missed a swap that kept the count)."""
    import shutil

    ds = AV2Dataset(synthetic_root, "train", progress=False)
    shutil.rmtree(synthetic_root / "train" / "syn-002")
    fewer = AV2Dataset(synthetic_root, "train", progress=False)
    assert fewer.scenario_ids == ["syn-000", "syn-001"] and fewer.summary.processed == 0
    _write(synthetic_root, "syn-007", seed=7)           # the same count as the first index saw
    swapped = AV2Dataset(synthetic_root, "train", progress=False)
    assert swapped.scenario_ids == ["syn-000", "syn-001", "syn-007"] and swapped.summary.processed == 1
    before = swapped[1]["agent"].pos.clone()
    _write(synthetic_root, "syn-001", seed=5)           # rewritten in place under its old name
    for f in (synthetic_root / "train" / "syn-001").iterdir():
        os.utime(f, ns=(f.stat().st_atime_ns, f.stat().st_mtime_ns + 10**9))
    rewritten = AV2Dataset(synthetic_root, "train", progress=False)
    assert rewritten.summary.processed == 1 and rewritten.summary.skipped == 2
    ref = process_scene(synthetic_root / "train" / "syn-001", FFINetConfig())
    assert torch.equal(rewritten[1]["agent"].pos, ref["agent"].pos)
    assert not torch.equal(rewritten[1]["agent"].pos, before)
    assert AV2Dataset(synthetic_root, "train", progress=False).summary is None   # and now it is current
    assert ds.cache_dir == rewritten.cache_dir
    shutil.rmtree(synthetic_root / "train")            # a cache without its raw split is served as it is
    gone = AV2Dataset(synthetic_root, "train", progress=False)
    assert gone.scenario_ids == ["syn-000", "syn-001", "syn-007"] and torch.equal(gone[1]["agent"].pos, ref["agent"].pos)


def test_rewritten_scene_that_fails_is_not_served_from_the_old_cache(synthetic_root):
    AV2Dataset(synthetic_root, "train", progress=False)
    bad = next((synthetic_root / "train" / "syn-001").glob("scenario_*.parquet"))
    bad.write_bytes(b"not a parquet file")
    ds = AV2Dataset(synthetic_root, "train", progress=False)
    assert ds.scenario_ids == ["syn-000", "syn-002"] and "syn-001" in ds.failed
    assert AV2Dataset(synthetic_root, "train", progress=False).scenario_ids == ["syn-000", "syn-002"]


def test_index_of_an_older_version_is_trusted_and_upgraded(synthetic_root):
    import json

    ds = AV2Dataset(synthetic_root, "train", progress=False)
    index = json.loads((ds.cache_dir / "index.json").read_text())
    del index["raw"]                                   # as written before fingerprints
    (ds.cache_dir / "index.json").write_text(json.dumps(index))
    again = AV2Dataset(synthetic_root, "train", progress=False)
    assert again.summary.processed == 0 and again.summary.skipped == 3 and len(again) == 3
    assert "raw" in json.loads((ds.cache_dir / "index.json").read_text())


def test_crash_while_writing_leaves_no_partial_file(synthetic_root, monkeypatch):
    real_save = torch.save

    def dying_save(obj, f, *args, **kwargs):
        real_save(obj, f, *args, **kwargs)
        with open(f, "r+b") as fh:   # half the bytes are on disk when the process "dies"
            fh.truncate(os.path.getsize(f) // 2)
        raise KeyboardInterrupt("killed while writing")

    monkeypatch.setattr(dataset_mod.torch, "save", dying_save)
    with pytest.raises(KeyboardInterrupt):
        AV2Dataset(synthetic_root, "train", progress=False)
    monkeypatch.undo()
    cache = next((synthetic_root / "processed").iterdir())
    assert list(cache.glob("*.pt")) == []          # nothing half-written under a real name
    ds = AV2Dataset(synthetic_root, "train", progress=False)
    assert len(ds) == 3 and not list(cache.glob(".*.tmp"))


def test_stale_temp_files_are_removed(synthetic_root):
    ds = AV2Dataset(synthetic_root, "train", progress=False)
    (ds.cache_dir / "index.json").unlink()
    (ds.cache_dir / ".syn-009.pt.123.tmp").write_bytes(b"partial")
    AV2Dataset(synthetic_root, "train", progress=False)
    assert not list(ds.cache_dir.glob(".*.tmp"))


def test_corrupt_cached_scene_has_clear_error(synthetic_root):
    ds = AV2Dataset(synthetic_root, "train", progress=False)
    (ds.cache_dir / "syn-000.pt").write_bytes(b"not a torch file")
    with pytest.raises(SceneError, match="syn-000.pt: corrupt cached scene"):
        ds[0]
    with pytest.raises(SceneError, match="cached scene not found"):
        load_scene(ds.cache_dir / "nope.pt")


def test_missing_split_and_read_only_root(tmp_path, sample_dir, monkeypatch):
    with pytest.raises(FileNotFoundError, match="split folder not found"):
        AV2Dataset(tmp_path, "val", progress=False)
    # the shared sample is read-only: the cache goes to the user cache folder
    monkeypatch.setenv("FFINET_CACHE", str(tmp_path / "user-cache"))
    root = sample_dir.parent.parent
    if os.stat(root).st_mode & 0o222:
        pytest.skip("shared data is writable here; the read-only fallback is not exercised")
    ds = AV2Dataset(root, sample_dir.parent.name, progress=False)
    assert len(ds) == 1 and str(ds.cache_dir).startswith(str(tmp_path / "user-cache"))


def test_loader_batches_scenes(synthetic_root):
    ds = AV2Dataset(synthetic_root, "train", progress=False)
    batch = next(iter(DataLoader(ds, batch_size=3, num_workers=2)))
    assert batch.num_graphs == 3
    assert batch.scenario_id == ds.scenario_ids
    assert batch.origin.shape == (3, 2) and batch.origin.dtype == torch.float64
    assert batch["agent"].num_nodes == sum(ds[i]["agent"].num_nodes for i in range(3))


def test_real_sample_through_dataset(sample_dir, tmp_path):
    root = tmp_path / "root"
    (root / "val").mkdir(parents=True)
    (root / "val" / sample_dir.name).symlink_to(sample_dir)   # read in place, never copied
    ds = AV2Dataset(root, "val", progress=False)
    assert len(ds) == 1 and ds[0].scenario_id == sample_dir.name


def _assert_same_graph(a, b):
    assert a.node_types == b.node_types and sorted(a.edge_types) == sorted(b.edge_types)
    for store_a in a.node_stores + a.edge_stores:
        key = store_a._key
        store_b = b[key] if key is not None else b
        assert sorted(store_a.keys()) == sorted(store_b.keys()), key
        for k, v in store_a.items():
            if isinstance(v, torch.Tensor):
                assert v.dtype == store_b[k].dtype and torch.equal(v, store_b[k]), (key, k)
            else:
                assert v == store_b[k], (key, k)


def direct_graph(scenario_dir, cfg):
    """A scene graph built straight from the files, bypassing the cache record: read ->
    decompose -> tensors of the decomposed arrays -> topology and radius edges."""
    import numpy as np

    from ffinet_pyg.data import decompose, find_scenario_files, read_map, read_scenario
    from ffinet_pyg.data.graph import L2L, add_radius_edges, lane_topology

    parquet, map_json = find_scenario_files(scenario_dir)
    dec = decompose(read_scenario(parquet), read_map(map_json), cfg)
    data = HeteroData()
    data.scenario_id, data.city = dec.scenario_id, dec.city
    data.origin = torch.tensor(dec.origin, dtype=torch.float64).view(1, 2)
    data.theta = torch.tensor([dec.theta], dtype=torch.float64)
    a = dec.agent
    agent = data["agent"]
    agent.num_nodes = len(a["pos"])
    for k in ("pos", "heading", "x", "y"):
        agent[k] = torch.tensor(np.asarray(a[k]), dtype=torch.float32)
    for k in ("x_mask", "y_mask", "loss_mask"):
        agent[k] = torch.tensor(np.asarray(a[k]), dtype=torch.bool)
    for k in ("object_type", "category"):
        agent[k] = torch.tensor(np.asarray(a[k]).astype(np.int64))
    agent.track_id = [str(t) for t in a["track_id"]]
    ln = dec.lane
    lane = data["lane"]
    lane.num_nodes = len(ln["pos"])
    for k in ("pos", "heading", "x"):
        lane[k] = torch.tensor(np.asarray(ln[k]), dtype=torch.float32)
    for k in ("lane_type", "left_mark", "right_mark", "turn", "segment_id"):
        lane[k] = torch.tensor(np.asarray(ln[k]).astype(np.int64))
    lane.is_intersection = torch.tensor(np.asarray(ln["is_intersection"], bool))
    topo = dec.lane_topology
    l2l = lane_topology(np.asarray(topo["successor"], np.int64).reshape(-1, 2), np.asarray(topo["left_neighbor"]),
                        np.asarray(topo["right_neighbor"]), lane.pos, cfg.lane_points - 1, cfg.lane_dilations,
                        lane_heading=lane.heading, neighbor_filter=cfg.lane_neighbor_filter,
                        max_dist=cfg.lane_neighbor_max_dist, max_angle=cfg.lane_neighbor_max_angle)
    data[L2L].edge_index, data[L2L].relation = l2l["edge_index"], l2l["relation"]
    return add_radius_edges(data, cfg)


def test_compact_cache_rebuilds_the_whole_graph_exactly(sample_dir, tmp_path):
    """The cache keeps no edges and no lane nodes; what loading rebuilds equals the graph built
    straight from the files without the cache record (:func:`direct_graph`), every tensor bit for
    bit (the real scene and a synthetic one)."""
    from ffinet_pyg.data.synthetic import write_synthetic_scenario

    root = tmp_path / "root"
    (root / "val").mkdir(parents=True)
    (root / "val" / sample_dir.name).symlink_to(sample_dir)
    write_synthetic_scenario(root / "val", "syn-000", seed=3, num_agents=20)
    cfg = FFINetConfig(lane_points=5)
    ds = AV2Dataset(root, "val", config=cfg, progress=False)
    for i, sid in enumerate(ds.scenario_ids):
        raw = torch.load(ds.cache_dir / f"{sid}.pt", weights_only=True)
        assert raw["version"] == dataset_mod.FORMAT_VERSION
        flat = repr(raw["record"].keys()) + repr(raw["record"]["agent"].keys())
        assert "edge_index" not in flat and "lane" not in raw["record"]     # segments only
        _assert_same_graph(ds[i], direct_graph(root / "val" / sid, cfg))
        _assert_same_graph(ds[i], process_scene(root / "val" / sid, cfg))


def test_cache_of_another_format_is_not_read(synthetic_root, monkeypatch):
    """A cache folder written in another format is never reused: the format is part of the key,
    and a stray file of another format is reported as such, naming it."""
    from ffinet_pyg import config as config_mod

    key = FFINetConfig().scene_key()
    monkeypatch.setattr(config_mod, "CACHE_FORMAT", config_mod.CACHE_FORMAT + 1)
    assert FFINetConfig().scene_key() != key
    monkeypatch.undo()
    ds = AV2Dataset(synthetic_root, "train", progress=False)
    torch.save({"version": 1, "graph": {}, "nodes": {}, "edges": {}}, ds.cache_dir / "syn-000.pt")
    with pytest.raises(SceneError, match="syn-000.pt: corrupt cached scene.*format version"):
        ds[0]


def test_a_second_preprocess_leaves_a_running_one_alone(synthetic_root, monkeypatch):
    """Temp files of a process that still runs survive another run's start-up; a dead process's go;
    a scene that cannot be written fails alone, named, and the rest of the split is processed."""
    import subprocess
    import sys

    ds = AV2Dataset(synthetic_root, "train", progress=False)
    (ds.cache_dir / "index.json").unlink()
    (ds.cache_dir / "syn-001.pt").unlink()
    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        mine = ds.cache_dir / f".syn-001.pt.{alive.pid}.tmp"
        mine.write_bytes(b"in flight")
        dead = ds.cache_dir / ".syn-009.pt.999999999.tmp"
        dead.write_bytes(b"left by a killed run")
        real_save = torch.save

        def failing_save(obj, f, *args, **kwargs):
            if "syn-001" in str(f):
                raise OSError(28, "No space left on device")
            return real_save(obj, f, *args, **kwargs)
        monkeypatch.setattr(dataset_mod.torch, "save", failing_save)
        again = AV2Dataset(synthetic_root, "train", progress=False)
        assert mine.exists() and not dead.exists()
        assert set(again.failed) == {"syn-001"} and "No space left on device" in again.failed["syn-001"]
        assert "syn-001.pt" in again.failed["syn-001"] and len(again) == 2
    finally:
        alive.kill()


def test_a_dead_preprocessing_worker_is_an_error_not_a_hang(synthetic_root, tmp_path):
    """A worker process that dies (here: every worker, as a script without a ``__main__`` guard
    makes them, re-running the script on start) ends preprocessing with an error that says what
    is kept, where ``multiprocessing.Pool`` replaced the dead workers and waited forever."""
    import subprocess
    import sys

    script = tmp_path / "no_main_guard.py"
    script.write_text("from ffinet_pyg.data import AV2Dataset, dataset\n"
                      "dataset.MIN_SCENES_PER_WORKER = 1\n"
                      f"AV2Dataset({str(synthetic_root)!r}, 'train', workers=2, progress=False)\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [os.getcwd(), os.environ.get("PYTHONPATH")])))
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode != 0
    assert "PreprocessError" in res.stderr and "worker process died" in res.stderr
    assert "a rerun resumes" in res.stderr and "__main__" in res.stderr


ORPHAN_SCRIPT = r"""
import time
from ffinet_pyg.data import dataset

if __name__ == "__main__":
    with dataset.worker_pool(2) as pool:
        futures = [pool.submit(time.sleep, 120) for _ in range(2)]
        time.sleep(1.0)                           # both workers started and busy
        print(" ".join(str(pid) for pid in pool._processes), flush=True)
        time.sleep(120)
"""


def test_preprocessing_workers_end_when_their_parent_is_killed(tmp_path):
    """SIGKILL of the process that runs preprocessing (no clean-up runs) ends its worker processes
    within seconds, instead of leaving them holding CPU and files."""
    import signal
    import subprocess
    import sys
    import time

    def alive(pid):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        try:
            with open(f"/proc/{pid}/stat") as f:
                return f.read().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return True

    script = tmp_path / "pool.py"
    script.write_text(ORPHAN_SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                            env=dict(os.environ, OMP_NUM_THREADS="1"))
    try:
        workers = [int(p) for p in proc.stdout.readline().split()]
        assert len(workers) == 2 and all(alive(p) for p in workers)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.time() + 30           # seconds, even on a loaded 2-core machine
        while time.time() < deadline and any(alive(p) for p in workers):
            time.sleep(0.1)
        assert not any(alive(p) for p in workers), "workers outlived their killed parent"
    finally:
        proc.kill()


def test_kept_graphs_equal_rebuilt_ones_and_need_no_file(synthetic_root):
    from ffinet_pyg.runtime import keep_graphs_in_memory as keep_in_memory

    plain = AV2Dataset(synthetic_root, "train", progress=False)
    kept = AV2Dataset(synthetic_root, "train", progress=False, keep_in_memory=True)
    first = kept[1]
    ref = plain[1]
    for store in ("agent", "lane"):
        for key, value in ref[store].items():
            if torch.is_tensor(value):
                assert torch.equal(first[store][key], value), (store, key)
    for et in ref.edge_types:
        assert torch.equal(first[et].edge_index, ref[et].edge_index), et
    # served from memory: the cache file is no longer read (a moved file does not matter) ...
    path = kept.cache_dir / "syn-001.pt"
    moved = path.with_suffix(".moved")
    os.replace(path, moved)
    try:
        assert kept[1] is first
        with pytest.raises(Exception):
            plain[1]
    finally:
        os.replace(moved, path)
    # ... and a transform gets a copy, so the kept graph stays as it was built
    def shift(data):
        data["agent"].pos += 100.0
        return data
    kept.transform = shift
    assert torch.allclose(kept[1]["agent"].pos, ref["agent"].pos + 100.0)
    assert torch.equal(kept[1]["agent"].pos, ref["agent"].pos + 100.0)    # not shifted twice
    assert kept.memory_estimate() > 3 * 65536
    # --keep-in-memory: on / off as asked; auto by the estimate against the memory available
    assert keep_in_memory("on", [plain]) and not keep_in_memory("off", [plain])
    assert keep_in_memory("auto", [plain]) and not keep_in_memory("auto", [plain], copies=10 ** 9)
