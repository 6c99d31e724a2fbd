"""Graph build time and preprocessing throughput.

    python benchmarks/graph_build.py --out benchmarks/results/graph_build.json

Measures, on the real Argoverse 2 sample and on synthetic Argoverse 2-size scenes
(60 agents, 2,016 lane nodes):

1. radius + nearest edges of one scene: ``torch_cluster`` vs pure-torch pairwise
   distances (``cdist``) vs a naive Python loop;
2. the whole scene graph (edges, lane topology, tensors) of one scene;
3. the same edges for a batch of 64 scenes in one call (per-batch build);
4. the scene cache: bytes of the compact record a cache file keeps against the whole
   graph, and the time to read a record and rebuild its graph (what every load costs);
5. preprocessing throughput per core: the fast reader path against av2's object
   loaders, and a multi-worker run of ``process_split``.

Per-scene timings run with one torch thread (one core), as preprocessing workers do.
"""

from __future__ import annotations

import argparse
import io
import os
import tempfile
import time
from pathlib import Path

from common import machine, print_table, shared_sample, timeit, write_json

import torch  # noqa: E402
from torch_geometric.loader import DataLoader  # noqa: E402

from ffinet_pyg.config import FFINetConfig  # noqa: E402
from ffinet_pyg.data import (add_radius_edges, decompose, find_scenario_files,  # noqa: E402
                             nearest_source, process_scene, process_split, radius_edges, read_map,
                             read_scenario)
from ffinet_pyg.data.dataset import FORMAT_VERSION, process_record  # noqa: E402
from ffinet_pyg.data.graph import build_scene_graph, graph_from_record  # noqa: E402
from ffinet_pyg.data.synthetic import write_synthetic_scenario  # noqa: E402

CFG = FFINetConfig()


def naive_edges(data, cfg):
    """Reference build: Python loops over every node pair."""
    a = data["agent"].pos.tolist()
    ln = data["lane"].pos.tolist()
    out = {}
    for name, src, dst, r in (("a2l", a, ln, cfg.radius_a2l), ("l2a", ln, a, cfg.radius_l2a),
                              ("a2a", a, a, cfg.radius_a2a)):
        out[name] = [(j, i) for i, (xi, yi) in enumerate(dst) for j, (xj, yj) in enumerate(src)
                     if (xj - xi) ** 2 + (yj - yi) ** 2 < r * r]
    out["nearest_lane"] = [min(range(len(ln)), key=lambda j: (ln[j][0] - x) ** 2 + (ln[j][1] - y) ** 2)
                           for x, y in a]
    out["nearest_agent"] = [min(range(len(a)), key=lambda j: (a[j][0] - x) ** 2 + (a[j][1] - y) ** 2)
                            for x, y in ln]
    return out


def edge_build_rows(name, data, repeat):
    rows, res = [], {}
    for method in ("cluster", "cdist"):
        t = timeit(lambda: add_radius_edges(data, CFG, method), repeat=repeat)
        res[method] = t
    t = timeit(lambda: naive_edges(data, CFG), repeat=3, warmup=0)
    res["naive_python"] = t
    fastest = min(res["cluster"]["median_ms"], res["cdist"]["median_ms"])
    for method, t in res.items():
        rows.append([name, method, data["agent"].num_nodes, data["lane"].num_nodes, t["median_ms"],
                     res["naive_python"]["median_ms"] / t["median_ms"]])
    res["speedup_vs_naive"] = res["naive_python"]["median_ms"] / fastest
    return rows, res


def per_type_batch(batch, method):
    a, ln = batch["agent"], batch["lane"]
    ba, bl = a.batch, ln.batch
    out = {}
    out["a2l"] = timeit(lambda: radius_edges(a.pos, ln.pos, CFG.radius_a2l, ba, bl, method), repeat=5)
    out["l2a"] = timeit(lambda: radius_edges(ln.pos, a.pos, CFG.radius_l2a, bl, ba, method), repeat=5)
    out["a2a"] = timeit(lambda: radius_edges(a.pos, a.pos, CFG.radius_a2a, ba, ba, method), repeat=5)
    out["nearest_lane"] = timeit(lambda: nearest_source(ln.pos, a.pos, bl, ba, method), repeat=5)
    out["nearest_agent"] = timeit(lambda: nearest_source(a.pos, ln.pos, ba, bl, method), repeat=5)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="benchmarks/results/graph_build.json")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--scenes", type=int, default=256, help="scenes in the multi-worker run")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--quick", action="store_true", help="fewer repeats (smoke test)")
    args = parser.parse_args()
    repeat = 5 if args.quick else 30
    torch.set_num_threads(1)
    result = {"machine": machine(), "config": CFG.to_dict()}
    tmp = Path(tempfile.mkdtemp(prefix="ffinet-bench-"))

    sample = shared_sample()
    real = process_scene(sample, CFG)
    synth_dir = write_synthetic_scenario(tmp / "synth", "synth-000", seed=0)
    synth = process_scene(synth_dir, CFG)

    # 1. edges of one scene
    rows = []
    result["edges_one_scene"] = {}
    for name, data in (("real sample", real), ("synthetic AV2-size", synth)):
        r, res = edge_build_rows(name, data, repeat)
        rows += r
        result["edges_one_scene"][name] = res
    print_table("1. radius + nearest edges of one scene (a2l, l2a, a2a, nearest both ways, relative features)",
                ["scene", "method", "agents", "lane nodes", "ms", "x faster than naive"], rows)

    # 2. the whole graph of one scene
    rows = []
    result["graph_one_scene"] = {}
    for name, folder in (("real sample", sample), ("synthetic AV2-size", synth_dir)):
        scen, lanes = read_scenario(find_scenario_files(folder)[0]), read_map(find_scenario_files(folder)[1])
        dec = decompose(scen, lanes, CFG)
        t = timeit(lambda: build_scene_graph(dec, CFG), repeat=repeat)   # default: torch_cluster
        result["graph_one_scene"][name] = t
        rows.append([name, t["median_ms"]])
    print_table("2. whole scene graph from a decomposed scene (edges + lane topology + tensors)",
                ["scene", "ms"], rows)

    # 3. a batch of scenes, built in one call with batch vectors
    scenes = [synth] + [process_scene(write_synthetic_scenario(tmp / "synth", f"synth-{i:03d}", seed=i), CFG)
                        for i in range(1, args.batch)]
    batch = next(iter(DataLoader(scenes, batch_size=args.batch)))
    cluster = per_type_batch(batch, "cluster")
    whole = timeit(lambda: add_radius_edges(batch, CFG, "cluster"), repeat=5)
    per_scene_cdist = timeit(lambda: [add_radius_edges(s, CFG, "cdist") for s in scenes], repeat=3)
    result["batch"] = {"batch_size": args.batch, "agents": batch["agent"].num_nodes,
                       "lane_nodes": batch["lane"].num_nodes, "cluster_per_type": cluster,
                       "cluster_all_edges": whole, "cdist_scene_by_scene": per_scene_cdist}
    rows = [[k, v["median_ms"]] for k, v in cluster.items()]
    rows += [["all edges + relative features (torch_cluster, one call)", whole["median_ms"]],
             ["all edges, scene by scene with cdist", per_scene_cdist["median_ms"]]]
    print_table(f"3. batch of {args.batch} synthetic scenes ({batch['agent'].num_nodes} agents, "
                f"{batch['lane'].num_nodes} lane nodes), torch_cluster with batch vectors", ["edges", "ms"], rows)

    # 4. what the cache stores: compact records, the graph rebuilt on loading
    def whole_graph_bytes(data):   # the graph with every node and edge tensor, as cache format 1 stored it
        stores = {str(st._key): {k: v for k, v in st.items() if isinstance(v, torch.Tensor)}
                  for st in data.node_stores + data.edge_stores}
        buf = io.BytesIO()
        torch.save(stores, buf)
        return len(buf.getvalue())
    result["cache"] = {}
    rows = []
    for name, folder, data in (("real sample", sample, real), ("synthetic AV2-size", synth_dir, synth)):
        buf = io.BytesIO()
        torch.save({"version": FORMAT_VERSION, "record": process_record(folder, CFG)}, buf)
        raw = buf.getvalue()
        t_read = timeit(lambda: torch.load(io.BytesIO(raw), weights_only=True), repeat=repeat)
        rec = torch.load(io.BytesIO(raw), weights_only=True)["record"]
        t_build = timeit(lambda: graph_from_record(rec), repeat=repeat)
        full = whole_graph_bytes(data)
        result["cache"][name] = {"record_bytes": len(raw), "whole_graph_bytes": full, "read_ms": t_read["median_ms"],
                                 "rebuild_ms": t_build["median_ms"]}
        rows.append([name, len(raw) / 1024, full / 1024, t_read["median_ms"], t_build["median_ms"]])
    print_table("4. scene cache: compact record (stored) vs the whole graph (rebuilt on loading)",
                ["scene", "record KiB", "whole graph KiB", "read ms", "rebuild ms"], rows)

    # 5. preprocessing throughput
    parquet, map_json = find_scenario_files(sample)
    out_file = tmp / "one.pt"

    def fast():
        torch.save({"version": FORMAT_VERSION, "record": process_record(sample, CFG)}, out_file)

    def av2_loader():
        from av2.datasets.motion_forecasting.scenario_serialization import load_argoverse_scenario_parquet
        from av2.map.map_api import ArgoverseStaticMap

        load_argoverse_scenario_parquet(parquet)
        ArgoverseStaticMap.from_json(map_json)

    t_fast = timeit(fast, repeat=repeat)
    t_read = timeit(lambda: (read_scenario(parquet), read_map(map_json)), repeat=repeat)
    t_av2 = timeit(av2_loader, repeat=max(5, repeat // 3))
    split = tmp / "raw" / "train"
    split.mkdir(parents=True)
    for i in range(args.scenes):
        (split / f"copy-{i:04d}").symlink_to(sample)
    start = time.perf_counter()
    summary = process_split(split, tmp / "cache", CFG, workers=args.workers, progress=False)
    wall = time.perf_counter() - start
    result["preprocess"] = {
        "fast_path_ms_per_scene": t_fast["median_ms"], "fast_scenes_per_s_per_core": 1e3 / t_fast["median_ms"],
        "fast_reader_only_ms": t_read["median_ms"], "av2_loader_ms": t_av2["median_ms"],
        "av2_loader_scenes_per_s_per_core": 1e3 / t_av2["median_ms"],
        "whole_pipeline_vs_av2_loader_alone": t_av2["median_ms"] / t_fast["median_ms"],
        "reader_vs_av2_loader": t_av2["median_ms"] / t_read["median_ms"],
        "process_split": {"scenes": args.scenes, "workers": summary.workers, "wall_s": wall,
                          "scenes_per_s": args.scenes / wall, "failed": len(summary.failed)},
    }
    print_table("5. preprocessing the real sample, one core", ["path", "ms / scene", "scenes / s"],
                [["fast: read + decompose + save the record", t_fast["median_ms"], 1e3 / t_fast["median_ms"]],
                 ["fast reader only (parquet + map)", t_read["median_ms"], 1e3 / t_read["median_ms"]],
                 ["av2 object loaders only (reference)", t_av2["median_ms"], 1e3 / t_av2["median_ms"]]])
    print(f"  whole fast pipeline is {t_av2['median_ms'] / t_fast['median_ms']:.1f}x faster than av2's loaders "
          f"alone; the reader {t_av2['median_ms'] / t_read['median_ms']:.1f}x")
    print(f"  process_split: {args.scenes} scenes, {summary.workers} workers, {wall:.2f} s wall "
          f"({args.scenes / wall:.0f} scenes/s including worker start-up)")
    write_json(args.out, result)


if __name__ == "__main__":
    main()
