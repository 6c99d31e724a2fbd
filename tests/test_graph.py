"""Graph construction against brute-force references."""


import numpy as np
import pytest
import torch
from torch_geometric.loader import DataLoader

from ffinet_pyg.config import FFINetConfig
from ffinet_pyg.data import (A2A, A2L, L2A, L2L, NEAREST_AGENT, NEAREST_LANE, add_radius_edges,
                             lane_relation_names, nearest_source, process_scene, radius_edges)
from ffinet_pyg.data.graph import lane_topology
from ffinet_pyg.geometry import relative_pose, wrap_angle

CFG = FFINetConfig()


def brute_radius(pos_src, pos_dst, r, b_src=None, b_dst=None):
    """Every (src, dst) pair closer than r in the same scene, by explicit loops."""
    pairs = set()
    for i in range(len(pos_dst)):
        for j in range(len(pos_src)):
            if b_src is not None and b_src[j] != b_dst[i]:
                continue
            if float(((pos_src[j] - pos_dst[i]) ** 2).sum()) < r * r:
                pairs.add((j, i))
    return pairs


def as_pairs(ei):
    return set(map(tuple, ei.t().tolist()))


@pytest.mark.parametrize("method", ["cluster", "cdist"])
@pytest.mark.parametrize("seed", range(3))
def test_radius_edges_equal_brute_force(method, seed):
    g = torch.Generator().manual_seed(seed)
    pos_src = torch.rand(150, 2, generator=g) * 60
    pos_dst = torch.rand(90, 2, generator=g) * 60
    b_src = torch.sort(torch.randint(0, 4, (150,), generator=g)).values
    b_dst = torch.sort(torch.randint(0, 4, (90,), generator=g)).values
    for r in (3.0, 7.0, 100.0):
        assert as_pairs(radius_edges(pos_src, pos_dst, r, method=method)) == brute_radius(pos_src, pos_dst, r)
        got = as_pairs(radius_edges(pos_src, pos_dst, r, b_src, b_dst, method=method))
        assert got == brute_radius(pos_src, pos_dst, r, b_src, b_dst)
    # self loops are part of a radius graph of a set with itself (a2a)
    loops = as_pairs(radius_edges(pos_src, pos_src, 5.0, b_src, b_src, method=method))
    assert all((i, i) in loops for i in range(150))


@pytest.mark.parametrize("method", ["cluster", "cdist"])
def test_nearest_equals_brute_force(method):
    g = torch.Generator().manual_seed(7)
    pos_src, pos_dst = torch.rand(200, 2, generator=g) * 80, torch.rand(50, 2, generator=g) * 80
    b_src = torch.sort(torch.randint(0, 3, (200,), generator=g)).values
    b_dst = torch.sort(torch.randint(0, 3, (50,), generator=g)).values
    src, dst = nearest_source(pos_src, pos_dst, b_src, b_dst, method=method)
    assert dst.tolist() == list(range(50))
    for s, d in zip(src.tolist(), dst.tolist()):
        same = (b_src == b_dst[d]).nonzero().view(-1)
        best = same[((pos_src[same] - pos_dst[d]) ** 2).sum(-1).argmin()]
        assert s == int(best)


def brute_lane_topology(successor, left, right, pos, n, dilations):
    """Reference: walk the node-level successor graph d steps by breadth-first search."""
    num_seg = len(left)
    nxt = {u: set() for u in range(num_seg * n)}
    for s in range(num_seg):
        for k in range(n - 1):
            nxt[s * n + k].add(s * n + k + 1)
    for a, b in successor:
        nxt[a * n + n - 1].add(b * n)
    names = lane_relation_names(dilations)
    edges = {name: set() for name in names}
    for d in dilations:
        for u in nxt:
            frontier = {u}
            for _ in range(d):
                frontier = set().union(*(nxt[w] for w in frontier)) if frontier else set()
            for v in frontier:
                edges[f"pre{d}"].add((u, v))   # u is d steps before v
                edges[f"suc{d}"].add((v, u))
    for name, nb in (("left", left), ("right", right)):
        for s in range(num_seg):
            if nb[s] < 0:
                continue
            for k in range(n):
                node = s * n + k
                cand = [nb[s] * n + j for j in range(n)]
                best = min(cand, key=lambda c: float(((pos[c] - pos[node]) ** 2).sum()))
                edges[name].add((best, node))
    return edges


def test_lane_topology_equals_reference(sample_files):
    from ffinet_pyg.data import read_map
    from ffinet_pyg.data.decompose import decompose_lanes, lane_nodes

    lanes = read_map(sample_files[1])
    cfg = FFINetConfig(lane_dilations=(1, 2, 3, 8))
    node = lane_nodes(decompose_lanes(lanes, np.zeros(2), 0.0, cfg))
    pos = torch.as_tensor(node["pos"], dtype=torch.float32)
    n = cfg.lane_points - 1
    got = lane_topology(lanes.successor, lanes.left_neighbor, lanes.right_neighbor, pos, n, cfg.lane_dilations)
    ref = brute_lane_topology(lanes.successor, lanes.left_neighbor, lanes.right_neighbor, pos, n,
                              cfg.lane_dilations)
    for r, name in enumerate(lane_relation_names(cfg.lane_dilations)):
        assert as_pairs(got["edge_index"][:, got["relation"] == r]) == ref[name], name


@pytest.mark.parametrize("n", [1, 2, 4, 9])
def test_dilated_lane_edges_equal_a_breadth_first_walk_on_branching_cyclic_graphs(n):
    """The dilated pre / suc edges come from segment-level joins (not node-level matrix powers): on
    random segment graphs with forks, merges, cycles, a self-loop, repeated successor pairs and
    segments of 1 to 9 nodes, they equal a breadth-first walk of the node graph at every dilation."""
    rng = np.random.default_rng(n)
    num_seg = 14
    pairs = rng.integers(0, num_seg, size=(20, 2))
    successor = np.concatenate([pairs, pairs[:3], [[5, 5]]]).astype(np.int64)       # repeats, a self-loop
    left = np.where(rng.random(num_seg) < 0.3, rng.integers(0, num_seg, num_seg), -1)
    right = np.full(num_seg, -1)
    pos = torch.as_tensor(rng.normal(size=(num_seg * n, 2)), dtype=torch.float32)
    dilations = (1, 2, 3, 4, 8, 16, 32)
    got = lane_topology(successor, left, right, pos, n, dilations)
    ref = brute_lane_topology(successor, left, right, pos, n, dilations)
    for r, name in enumerate(lane_relation_names(dilations)):
        assert as_pairs(got["edge_index"][:, got["relation"] == r]) == ref[name], name
    assert sum(len(v) for v in ref.values()) == got["edge_index"].size(1)             # no repeated edge


def test_scene_graph_edges_and_relative_features(synthetic_root):
    data = process_scene(synthetic_root / "train" / "syn-000", CFG)
    a, ln = data["agent"], data["lane"]
    for et, r in ((A2L, CFG.radius_a2l), (L2A, CFG.radius_l2a), (A2A, CFG.radius_a2a)):
        src = a if et[0] == "agent" else ln
        dst = a if et[2] == "agent" else ln
        store = data[et]
        assert as_pairs(store.edge_index) == brute_radius(src.pos, dst.pos, r)
        for e, (j, i) in enumerate(store.edge_index.t().tolist()):
            c, s = np.cos(float(dst.heading[i])), np.sin(float(dst.heading[i]))
            d = (src.pos[j] - dst.pos[i]).numpy()
            np.testing.assert_allclose(store.rel_pos[e].numpy(), [c * d[0] + s * d[1], -s * d[0] + c * d[1]],
                                       atol=1e-4)
            dh = float(src.heading[j] - dst.heading[i])
            assert abs(np.cos(dh - float(store.rel_heading[e])) - 1) < 1e-6
            assert -np.pi < float(store.rel_heading[e]) <= np.pi
    near = data[NEAREST_LANE].edge_index
    assert near[1].tolist() == list(range(a.num_nodes))
    d = torch.cdist(a.pos, ln.pos)
    torch.testing.assert_close(d.gather(1, near[0][:, None]).squeeze(1), d.min(1).values)
    assert data[NEAREST_AGENT].edge_index.size(1) == ln.num_nodes


def test_batch_has_no_cross_scene_edges_and_matches_per_batch_build(synthetic_root):
    scenes = [process_scene(synthetic_root / "train" / f"syn-{i:03d}", CFG) for i in range(3)]
    batch = next(iter(DataLoader(scenes, batch_size=3)))
    ba, bl = batch["agent"].batch, batch["lane"].batch
    for et in batch.edge_types:
        src, dst = batch[et].edge_index
        b_src = ba if et[0] == "agent" else bl
        b_dst = ba if et[2] == "agent" else bl
        assert torch.equal(b_src[src], b_dst[dst]), et
    before = {et: as_pairs(batch[et].edge_index) for et in (A2L, L2A, A2A, NEAREST_LANE, NEAREST_AGENT)}
    counts = {et: batch[et].num_edges for et in before}
    add_radius_edges(batch, CFG, method="cluster")     # the per-batch build
    for et in before:
        assert as_pairs(batch[et].edge_index) == before[et], et
        assert batch[et].num_edges == counts[et]
    rel_pos, rel_heading = relative_pose(batch["agent"].pos, batch["agent"].heading, batch["lane"].pos,
                                         batch["lane"].heading, batch[A2L].edge_index)
    torch.testing.assert_close(rel_pos, batch[A2L].rel_pos)
    torch.testing.assert_close(wrap_angle(rel_heading - batch[A2L].rel_heading),
                               torch.zeros_like(rel_heading), atol=1e-5, rtol=0)
    assert batch[L2L].relation.max() < len(lane_relation_names(CFG.lane_dilations))


def brute_filtered_side_edges(successor, nb, pos, heading, n, max_dist, max_angle):
    """Reference for LaneGCN's left / right rule: loop over every node."""
    preds = {s: set() for s in range(len(nb))}
    succs = {s: set() for s in range(len(nb))}
    for a, b in successor:
        succs[int(a)].add(int(b))
        preds[int(b)].add(int(a))
    edges = set()
    for s in range(len(nb)):
        if nb[s] < 0:
            continue
        segs = ({int(nb[s])} | preds[int(nb[s])] | succs[int(nb[s])]) - {s}
        cand = [c * n + j for c in sorted(segs) for j in range(n)]
        for k in range(n):
            node = s * n + k
            dist = [float(((pos[c] - pos[node]) ** 2).sum()) for c in cand]
            best = cand[int(np.argmin(dist))]
            dtheta = float((heading[best] - heading[node] + np.pi) % (2 * np.pi) - np.pi)
            if min(dist) < max_dist ** 2 and abs(dtheta) < max_angle:
                edges.add((best, node))
    return edges


def test_lane_neighbor_filter_equals_reference_and_drops_oncoming_lanes(sample_files):
    from ffinet_pyg.data import read_map
    from ffinet_pyg.data.decompose import decompose_lanes, lane_nodes

    lanes = read_map(sample_files[1])
    cfg = FFINetConfig()
    node = lane_nodes(decompose_lanes(lanes, np.zeros(2), 0.0, cfg))
    pos = torch.as_tensor(node["pos"], dtype=torch.float32)
    heading = torch.as_tensor(node["heading"], dtype=torch.float32)
    n = cfg.lane_points - 1
    names = lane_relation_names(cfg.lane_dilations)
    plain = lane_topology(lanes.successor, lanes.left_neighbor, lanes.right_neighbor, pos, n, cfg.lane_dilations)
    got = lane_topology(lanes.successor, lanes.left_neighbor, lanes.right_neighbor, pos, n, cfg.lane_dilations,
                        lane_heading=heading, neighbor_filter=True)
    oncoming = {}
    for side, nb in (("left", lanes.left_neighbor), ("right", lanes.right_neighbor)):
        r = names.index(side)
        ref = brute_filtered_side_edges(lanes.successor, nb, pos, heading, n, cfg.lane_neighbor_max_dist,
                                        cfg.lane_neighbor_max_angle)
        assert as_pairs(got["edge_index"][:, got["relation"] == r]) == ref, side
        # the unfiltered rule links oncoming lanes on this real map; the filter never does
        for name, topo in (("plain", plain), ("filtered", got)):
            src, dst = topo["edge_index"][:, topo["relation"] == r]
            d = torch.remainder(heading[src] - heading[dst] + np.pi, 2 * np.pi) - np.pi
            oncoming[name, side] = int((d.abs() > np.pi / 2).sum())
    assert oncoming["plain", "left"] + oncoming["plain", "right"] > 0
    assert oncoming["filtered", "left"] == oncoming["filtered", "right"] == 0
    # predecessor / successor edges are the same with and without the filter
    pre_suc = got["relation"] < 2 * len(cfg.lane_dilations)
    assert torch.equal(got["edge_index"][:, pre_suc], plain["edge_index"][:, plain["relation"] < 2 * len(cfg.lane_dilations)])
