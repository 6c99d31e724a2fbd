"""Scene graphs: a decomposed scene as a PyG ``HeteroData``.

Node types ``agent`` and ``lane``. Edge types (``docs/design.md``):

* ``('agent', 'a2l', 'lane')``: agents within ``radius_a2l`` (7 m) of a lane node;
* ``('lane', 'l2a', 'agent')``: lane nodes within ``radius_l2a`` (6 m) of an agent;
* ``('agent', 'a2a', 'agent')``: agents within ``radius_a2a`` (100 m), self loops included;
* ``('lane', 'l2l', 'lane')``: the map topology as LaneGCN, one edge type whose
  ``relation`` attribute indexes :func:`lane_relation_names` (predecessor and
  successor at each dilation, then left and right neighbour);
* ``('lane', 'nearest', 'agent')``: the nearest lane node of every agent, and
  ``('agent', 'nearest', 'lane')``: the nearest agent of every lane node
  (the pairs of the current fusion module, Eq. 8).

Edges point from source to target (PyG's ``flow="source_to_target"``). Radius
edges carry ``rel_pos`` (:math:`\\Delta p`, source position in the target's
frame) and ``rel_heading`` (:math:`\\Delta\\theta`).

The scene cache keeps a compact :func:`scene_record` (no edges, no lane nodes);
:func:`graph_from_record` rebuilds the whole graph each time a scene is loaded (in
the DataLoader's workers), and :func:`build_scene_graph` goes through the same two
steps, so both paths give identical graphs. Radius and nearest edges can also be
rebuilt for a whole batch at once (:func:`add_radius_edges` on a ``Batch``, with
batch vectors so no edge crosses scenes); ``benchmarks/graph_build.py`` measures both.
"""

from __future__ import annotations

import math
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch
from torch import Tensor
from torch_geometric.data import HeteroData

from ..config import SCENE_FIELDS, FFINetConfig
from ..geometry import relative_pose
from .decompose import DecomposedScene, lane_nodes

A2L = ("agent", "a2l", "lane")
L2A = ("lane", "l2a", "agent")
A2A = ("agent", "a2a", "agent")
L2L = ("lane", "l2l", "lane")
NEAREST_LANE = ("lane", "nearest", "agent")    # nearest lane node -> agent
NEAREST_AGENT = ("agent", "nearest", "lane")   # nearest agent -> lane node

#: ``method`` values of :func:`radius_edges` and :func:`nearest_source`.
METHODS = ("cluster", "cdist")


def lane_relation_names(dilations: Sequence[int]) -> List[str]:
    """Names of the ``relation`` values on ``l2l`` edges, in index order."""
    return [f"pre{d}" for d in dilations] + [f"suc{d}" for d in dilations] + ["left", "right"]


# ------------------------------------------------------------ radius edges
def _sq_dist(a: Tensor, b: Tensor) -> Tensor:
    """Exact squared distances ``[len(a), len(b)]`` (no matmul shortcut)."""
    return (a[..., :, None, :] - b[..., None, :, :]).square().sum(-1)


def radius_edges(pos_src: Tensor, pos_dst: Tensor, r: float,
                 batch_src: Optional[Tensor] = None, batch_dst: Optional[Tensor] = None,
                 method: str = "cluster") -> Tensor:
    """Edges ``src -> dst`` for every pair closer than ``r`` (same batch only).

    ``method="cluster"`` calls ``torch_cluster.radius`` (with no cap on the
    number of neighbours); ``"cdist"`` computes all pairwise distances, which
    is faster for one scene but quadratic in memory for a batch.
    Returns ``[2, E]`` sorted by target.
    """
    if pos_src.numel() == 0 or pos_dst.numel() == 0:
        return torch.empty(2, 0, dtype=torch.long, device=pos_dst.device)
    if method == "cluster":
        import torch_cluster

        idx = torch_cluster.radius(pos_src, pos_dst, r, batch_src, batch_dst,
                                   max_num_neighbors=pos_src.size(0))
        return idx.flip(0)
    if method == "cdist":
        mask = _sq_dist(pos_dst, pos_src) < r * r
        if batch_src is not None:
            mask &= batch_dst[:, None] == batch_src[None, :]
        dst, src = mask.nonzero(as_tuple=True)
        return torch.stack([src, dst])
    raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def nearest_source(pos_src: Tensor, pos_dst: Tensor,
                   batch_src: Optional[Tensor] = None, batch_dst: Optional[Tensor] = None,
                   method: str = "cluster") -> Tensor:
    """Edges ``[2, N_dst]`` from the nearest source node to every target node.

    Targets whose scene has no source node get no edge.
    """
    if pos_src.numel() == 0 or pos_dst.numel() == 0:
        return torch.empty(2, 0, dtype=torch.long, device=pos_dst.device)
    if method == "cluster":
        import torch_cluster

        idx = torch_cluster.knn(pos_src, pos_dst, 1, batch_src, batch_dst)
        return idx.flip(0)
    if method == "cdist":
        d = _sq_dist(pos_dst, pos_src)
        if batch_src is not None:
            d = d.masked_fill(batch_dst[:, None] != batch_src[None, :], float("inf"))
        src = d.argmin(1)
        dist = d.gather(1, src[:, None]).squeeze(1)
        dst = torch.arange(pos_dst.size(0), device=pos_dst.device)
        keep = torch.isfinite(dist)
        return torch.stack([src[keep], dst[keep]])
    raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def add_radius_edges(data: HeteroData, cfg: FFINetConfig, method: str = "cluster") -> HeteroData:
    """(Re)build a2l, l2a, a2a and nearest edges of a scene or a batch in place."""
    agent, lane = data["agent"], data["lane"]
    b_a = getattr(agent, "batch", None)
    b_l = getattr(lane, "batch", None)
    for etype, r in ((A2L, cfg.radius_a2l), (L2A, cfg.radius_l2a), (A2A, cfg.radius_a2a)):
        src, dst = (agent, lane) if etype == A2L else (lane, agent) if etype == L2A else (agent, agent)
        b_src = b_a if src is agent else b_l
        b_dst = b_a if dst is agent else b_l
        ei = radius_edges(src.pos, dst.pos, r, b_src, b_dst, method)
        rel_pos, rel_heading = relative_pose(src.pos, src.heading, dst.pos, dst.heading, ei)
        data[etype].edge_index = ei
        data[etype].rel_pos = rel_pos
        data[etype].rel_heading = rel_heading
    data[NEAREST_LANE].edge_index = nearest_source(lane.pos, agent.pos, b_l, b_a, method)
    data[NEAREST_AGENT].edge_index = nearest_source(agent.pos, lane.pos, b_a, b_l, method)
    return data


# ----------------------------------------------------------- lane topology
def lane_topology(successor: np.ndarray, left_neighbor: np.ndarray, right_neighbor: np.ndarray,
                  lane_pos: Tensor, nodes_per_segment: int, dilations: Sequence[int],
                  lane_heading: Optional[Tensor] = None, neighbor_filter: bool = False,
                  max_dist: float = 6.0, max_angle: float = math.pi / 4) -> Dict[str, Tensor]:
    """LaneGCN's lane-node topology as ``edge_index`` and ``relation``.

    Lane node ``s * n + k`` is node ``k`` of segment ``s`` (``n`` nodes a
    segment). Node-level successors chain the nodes of a segment and join a
    segment's last node to the first node of each successor segment.
    ``pre_d`` edges come from the node ``d`` steps back (paths of length
    ``d`` in the successor graph, as LaneGCN's matrix powers), ``suc_d`` from
    ``d`` steps ahead.

    ``left``/``right`` edges: without ``neighbor_filter``, from the closest node
    of the neighbouring segment. With it (LaneGCN's rule), every node of a
    segment takes the closest node among the neighbour segment *and that
    segment's predecessors and successors*, and keeps it only when it lies
    within ``max_dist`` and its heading differs by less than ``max_angle``
    (``lane_heading`` is then needed): av2's neighbour lists include oncoming
    lanes, which this drops.
    """
    n = nodes_per_segment
    num_seg = len(left_neighbor)
    num_nodes = num_seg * n
    pre, suc = [], []
    for uv in _dilated_successors(np.asarray(successor, dtype=np.int64).reshape(-1, 2), num_seg, n, dilations):
        uv = torch.as_tensor(uv, dtype=torch.long)   # (u, v): v is d steps after u
        pre.append(uv)                          # u -> v: predecessor message
        suc.append(uv.flip(0))                  # v -> u: successor message
    if neighbor_filter:
        if lane_heading is None:
            raise ValueError("lane_topology(neighbor_filter=True) needs lane_heading")
        side = [_filtered_side_edges(nb, successor, lane_pos, lane_heading, n, max_dist, max_angle)
                for nb in (left_neighbor, right_neighbor)]
    else:
        side = [_nearest_side_edges(nb, lane_pos, n) for nb in (left_neighbor, right_neighbor)]
    parts = pre + suc + side
    edge_index = torch.cat(parts, 1)
    relation = torch.cat([torch.full((p.size(1),), i, dtype=torch.long) for i, p in enumerate(parts)])
    # sorted by (target, relation, source): a batch of such scenes stays sorted, so the model
    # builds its sparse adjacency in O(E) (``relation_adjacency``) instead of sorting every batch
    key = (edge_index[1] * len(parts) + relation) * max(num_nodes, 1) + edge_index[0]
    order = torch.argsort(key)
    return dict(edge_index=edge_index[:, order], relation=relation[order])


def _dilated_successors(successor: np.ndarray, num_seg: int, n: int, dilations: Sequence[int]) -> List[np.ndarray]:
    r"""For each ``d`` of ``dilations``, the node pairs ``[2, E_d]`` ``(u, v)`` with a path of exactly
    ``d`` steps from ``u`` to ``v`` in the node-level successor graph: LaneGCN's matrix powers
    :math:`A^d`, without forming them.

    Every segment has ``n`` nodes, chained, and its last node leads to the first node of each
    successor segment, so a ``d``-step path from node ``k`` of segment ``s`` crosses exactly
    :math:`q = \lfloor (k + d) / n \rfloor` segment boundaries and ends at node :math:`k + d - qn` of
    a segment ``t`` that ``s`` reaches in exactly ``q`` segment steps. The node pairs are therefore
    the segment pairs of the ``q``-step reach (a few joins over the segment successor lists, which
    are tens of times smaller than the node graph) times the offsets ``k`` that give each ``q``.
    Scipy's sparse products did the same at the node level in 7-13 ms a scene, mostly per-call
    overhead; this is a handful of numpy calls (``tests/test_graph.py`` holds both to a
    breadth-first reference)."""
    d_max = max(dilations, default=0)
    q_max = (n - 1 + d_max) // n
    # the segment successor lists as CSR (duplicates kept: the reach below is made unique)
    order = np.argsort(successor[:, 0], kind="stable")
    nxt = successor[order, 1]
    ptr = np.zeros(num_seg + 1, dtype=np.int64)
    np.cumsum(np.bincount(successor[:, 0], minlength=num_seg), out=ptr[1:])
    reach = [np.arange(num_seg, dtype=np.int64) * (num_seg + 1)]    # q = 0: (s, s) as s * num_seg + t
    for _ in range(q_max):
        s, x = np.divmod(reach[-1], num_seg)
        count = ptr[x + 1] - ptr[x]
        flat = np.repeat(ptr[x] - np.cumsum(count) + count, count) + np.arange(count.sum())
        reach.append(np.unique(np.repeat(s, count) * num_seg + nxt[flat]))
    out = []
    for d in dilations:
        parts = []
        for q in range((d // n), min(q_max, (n - 1 + d) // n) + 1):
            k = np.arange(max(0, q * n - d), min(n - 1, (q + 1) * n - 1 - d) + 1)   # offsets with this q
            if len(k) == 0 or len(reach[q]) == 0:
                continue
            s, t = np.divmod(reach[q], num_seg)
            parts.append(np.stack([(s[:, None] * n + k[None]).ravel(), (t[:, None] * n + k[None] + d - q * n).ravel()]))
        out.append(np.concatenate(parts, 1) if parts else np.empty((2, 0), dtype=np.int64))
    return out


def _nearest_side_edges(nb: np.ndarray, lane_pos: Tensor, n: int) -> Tensor:
    """Every node of a segment with a neighbour gets the closest node of that neighbour."""
    seg = np.flatnonzero(nb >= 0)
    dst = torch.as_tensor(seg[:, None] * n + np.arange(n)[None], dtype=torch.long)   # [S', n]
    cand = torch.as_tensor(nb[seg][:, None] * n + np.arange(n)[None], dtype=torch.long)
    dist = _sq_dist(lane_pos[dst], lane_pos[cand])                                    # [S', n, n]
    src = cand.gather(1, dist.argmin(-1)) if len(seg) else cand
    return torch.stack([src.reshape(-1), dst.reshape(-1)])


def _filtered_side_edges(nb: np.ndarray, successor: np.ndarray, lane_pos: Tensor, lane_heading: Tensor,
                         n: int, max_dist: float, max_angle: float) -> Tensor:
    """LaneGCN's left / right rule, vectorized over segment pairs (see :func:`lane_topology`)."""
    from torch_scatter import scatter_min

    num_seg = len(nb)
    seg = np.flatnonzero(nb >= 0)
    if len(seg) == 0:
        return torch.empty(2, 0, dtype=torch.long)
    # candidate segments of s: nb[s], its predecessors and its successors. ``near`` lists, per
    # segment, itself and every segment linked to it either way (CSR arrays, no scipy objects:
    # this runs for every scene loaded)
    rows = np.concatenate([successor[:, 0], successor[:, 1], np.arange(num_seg)])
    cols = np.concatenate([successor[:, 1], successor[:, 0], np.arange(num_seg)])
    order = np.argsort(rows, kind="stable")
    near = cols[order]
    ptr = np.zeros(num_seg + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=num_seg), out=ptr[1:])
    start, count = ptr[nb[seg]], ptr[nb[seg] + 1] - ptr[nb[seg]]
    flat = np.repeat(start - np.cumsum(count) + count, count) + np.arange(count.sum())
    pair = np.unique(np.repeat(seg, count) * num_seg + near[flat])      # sorted by (segment, candidate)
    s_of, c_of = pair // num_seg, pair % num_seg
    other = s_of != c_of
    if not other.any():
        return torch.empty(2, 0, dtype=torch.long)
    s_of, c_of = s_of[other], c_of[other]
    arange = np.arange(n)[None]
    dst = torch.as_tensor(s_of[:, None] * n + arange, dtype=torch.long)  # [P, n]
    cand = torch.as_tensor(c_of[:, None] * n + arange, dtype=torch.long)  # [P, n]
    segs, group = np.unique(s_of, return_inverse=True)                  # target segments, pair -> segment
    group = torch.as_tensor(group, dtype=torch.long).view(-1)
    dist = _sq_dist(lane_pos[dst], lane_pos[cand])                       # [P, n, n]
    best_val, best_idx = dist.min(-1)                                    # per pair and target node
    val, arg = scatter_min(best_val, group, dim=0)                       # [S', n]: winning pair per node
    c_win = torch.as_tensor(c_of, dtype=torch.long)[arg]                 # winning candidate segment
    src = c_win * n + best_idx.gather(0, arg)                            # its closest node
    tgt = torch.as_tensor(segs, dtype=torch.long)[:, None] * n + torch.arange(n)[None]
    dtheta = torch.remainder(lane_heading[src] - lane_heading[tgt] + math.pi, 2 * math.pi) - math.pi
    keep = (val < max_dist ** 2) & (dtheta.abs() < max_angle)
    return torch.stack([src[keep], tgt[keep]])


# -------------------------------------------------------------- the graph
#: what :func:`scene_record` keeps, by part; everything else is rebuilt by :func:`graph_from_record`.
AGENT_FIELDS = ("pos", "heading", "x", "x_mask", "y", "y_mask", "loss_mask", "object_type", "category")
TOPOLOGY_FIELDS = ("successor", "left_neighbor", "right_neighbor")


def scene_record(dec: DecomposedScene, cfg: FFINetConfig) -> Dict:
    """What a scene cache file keeps: a scene graph minus everything :func:`graph_from_record`
    rebuilds cheaply (lane nodes from segment points, the l2l topology from the segment lists,
    radius and nearest edges with their relative poses).

    Plain dicts of tensors and strings (``torch.load(weights_only=True)``-safe). Arrays have
    their narrowest exact dtype (int8 / int32 for small integers, bool masks, float32 points);
    the config fields that the rebuild needs travel with it, so a record rebuilds without a config.
    """
    a, seg, topo = dec.agent, dec.lane_segment, dec.lane_topology
    small = lambda v: torch.as_tensor(np.asarray(v).astype(np.int8))    # noqa: E731  (enum codes)
    i32 = lambda v: torch.as_tensor(np.asarray(v).astype(np.int32))     # noqa: E731
    d = cfg.to_dict()
    return dict(
        scenario_id=dec.scenario_id, city=dec.city,
        origin=torch.as_tensor(dec.origin, dtype=torch.float64).view(1, 2),
        theta=torch.tensor([dec.theta], dtype=torch.float64),
        config={k: d[k] for k in SCENE_FIELDS},
        agent=dict(
            pos=torch.as_tensor(a["pos"], dtype=torch.float32), heading=torch.as_tensor(a["heading"], dtype=torch.float32),
            x=torch.as_tensor(a["x"], dtype=torch.float32), x_mask=torch.as_tensor(a["x_mask"], dtype=torch.bool),
            y=torch.as_tensor(a["y"], dtype=torch.float32), y_mask=torch.as_tensor(a["y_mask"], dtype=torch.bool),
            loss_mask=torch.as_tensor(a["loss_mask"], dtype=torch.bool),
            object_type=small(a["object_type"]), category=small(a["category"]),
            track_id=[str(t) for t in a["track_id"]]),
        lane_segment=dict(
            points=torch.as_tensor(seg["points"], dtype=torch.float32),
            lane_type=small(seg["lane_type"]), is_intersection=torch.as_tensor(np.asarray(seg["is_intersection"], bool)),
            left_mark=small(seg["left_mark"]), right_mark=small(seg["right_mark"]), turn=small(seg["turn"]),
            segment_id=torch.as_tensor(np.asarray(seg["segment_id"], np.int64))),
        lane_topology={k: i32(topo[k]) for k in TOPOLOGY_FIELDS},
    )


def graph_from_record(rec: Dict, method: str = "cluster") -> HeteroData:
    """A scene graph (every node and edge type) from a :func:`scene_record`."""
    cfg = FFINetConfig(**rec["config"])
    f32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    data = HeteroData()
    data.scenario_id = rec["scenario_id"]
    data.city = rec["city"]
    data.origin, data.theta = rec["origin"], rec["theta"]

    a = rec["agent"]
    agent = data["agent"]
    agent.num_nodes = a["pos"].size(0)
    for key in AGENT_FIELDS:
        agent[key] = a[key].long() if key in ("object_type", "category") else a[key]
    agent.track_id = list(a["track_id"])

    seg = {k: v.numpy() for k, v in rec["lane_segment"].items()}
    ln = lane_nodes(seg)
    lane = data["lane"]
    lane.num_nodes = len(ln["pos"])
    lane.pos, lane.heading, lane.x = f32(ln["pos"]), f32(ln["heading"]), f32(ln["x"])
    for key in ("lane_type", "left_mark", "right_mark", "turn", "segment_id"):
        lane[key] = torch.as_tensor(ln[key].astype(np.int64))
    lane.is_intersection = torch.as_tensor(ln["is_intersection"].astype(bool))

    topo = {k: v.numpy().astype(np.int64) for k, v in rec["lane_topology"].items()}
    l2l = lane_topology(topo["successor"].reshape(-1, 2), topo["left_neighbor"], topo["right_neighbor"],
                        lane.pos, cfg.lane_points - 1, cfg.lane_dilations, lane_heading=lane.heading,
                        neighbor_filter=cfg.lane_neighbor_filter, max_dist=cfg.lane_neighbor_max_dist,
                        max_angle=cfg.lane_neighbor_max_angle)
    data[L2L].edge_index = l2l["edge_index"]
    data[L2L].relation = l2l["relation"]
    return add_radius_edges(data, cfg, method)


def build_scene_graph(dec: DecomposedScene, cfg: FFINetConfig, method: str = "cluster") -> HeteroData:
    """A decomposed scene as a ``HeteroData`` with every edge type (through :func:`scene_record`,
    so a graph built here equals one read back from the scene cache)."""
    return graph_from_record(scene_record(dec, cfg), method)
