"""RelativeInteraction against a slow dense reference written from Eq. 7."""

import math

import pytest
import torch
from torch_geometric.data import Data, HeteroData
from torch_geometric.nn import HeteroConv

from ffinet_pyg.geometry import relative_pose
from ffinet_pyg.nn import RelativeInteraction


def reference(conv, x_src, x_dst, edge_index, rel_pos, rel_heading):
    """Eq. 7 literally: a loop over destination nodes and their incoming edges."""
    out = []
    for i in range(x_dst.size(0)):
        h = conv.dst_mlp(x_dst[i:i + 1])                              # MLP^2(e_i)
        total = torch.zeros(1, conv.out_channels)
        for e in (edge_index[1] == i).nonzero().view(-1).tolist():
            parts = []
            if conv.relative:
                angle = torch.stack([torch.cos(rel_heading[e:e + 1]), torch.sin(rel_heading[e:e + 1])], -1)
                dp = rel_pos[e:e + 1] / conv.pos_scale
                parts.append(torch.relu(conv.pos_mlp(dp) + conv.angle_mlp(angle)))
            j = int(edge_index[0, e])
            total = total + conv.message_mlp(torch.cat(parts + [h, x_src[j:j + 1]], -1))
        o = conv.update_mlp(h + total)
        out.append(o + x_dst[i:i + 1] if conv.residual else o)
    return torch.cat(out)


def random_bipartite(seed, n_src=13, n_dst=9, f_src=5, f_dst=7, n_edges=40):
    g = torch.Generator().manual_seed(seed)
    x_src, x_dst = torch.randn(n_src, f_src, generator=g), torch.randn(n_dst, f_dst, generator=g)
    # the last destination node is isolated
    edge_index = torch.stack([torch.randint(0, n_src, (n_edges,), generator=g),
                              torch.randint(0, n_dst - 1, (n_edges,), generator=g)])
    rel_pos = torch.randn(n_edges, 2, generator=g) * 10
    rel_heading = (torch.rand(n_edges, generator=g) * 2 - 1) * math.pi
    return x_src, x_dst, edge_index, rel_pos, rel_heading


@pytest.mark.parametrize("relative", [True, False])
@pytest.mark.parametrize("seed", range(3))
def test_equals_dense_reference(seed, relative):
    torch.manual_seed(seed)
    x_src, x_dst, ei, rel_pos, rel_heading = random_bipartite(seed)
    conv = RelativeInteraction((5, 7), 16, relative=relative).eval()
    out = conv((x_src, x_dst), ei, rel_pos=rel_pos, rel_heading=rel_heading)
    assert out.shape == (9, 16)
    torch.testing.assert_close(out, reference(conv, x_src, x_dst, ei, rel_pos, rel_heading),
                               atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("seed", range(2))
def test_residual_and_scaled_positions_equal_dense_reference(seed):
    torch.manual_seed(seed)
    x_src, x_dst, ei, rel_pos, rel_heading = random_bipartite(seed, f_dst=16)
    conv = RelativeInteraction((5, 16), 16, residual=True, pos_scale=10.0).eval()
    out = conv((x_src, x_dst), ei, rel_pos=rel_pos, rel_heading=rel_heading)
    torch.testing.assert_close(out, reference(conv, x_src, x_dst, ei, rel_pos, rel_heading), atol=1e-5, rtol=1e-5)
    # the scale is a change of input units: pos_scale s on metres == pos_scale 1 on metres / s
    plain = RelativeInteraction((5, 16), 16, residual=True).eval()
    plain.load_state_dict(conv.state_dict())
    torch.testing.assert_close(plain((x_src, x_dst), ei, rel_pos=rel_pos / 10.0, rel_heading=rel_heading), out)
    with pytest.raises(ValueError, match="residual"):
        RelativeInteraction((5, 7), 16, residual=True)


def test_residual_keeps_the_target_feature_among_many_neighbours():
    """With 40 neighbours, swapping a target's own input barely moves the paper's block but
    moves the residual block's output by as much as the input itself changed."""
    torch.manual_seed(0)
    n_src, h = 40, 32
    x_src = torch.randn(n_src, h)
    ei = torch.stack([torch.arange(n_src), torch.zeros(n_src, dtype=torch.long)])
    rel_pos, rel_heading = torch.randn(n_src, 2) * 30, torch.rand(n_src) * 6 - 3
    a, b = torch.randn(1, h), torch.randn(1, h)
    change = {}
    for residual in (False, True):
        conv = RelativeInteraction(h, h, residual=residual).eval()
        with torch.no_grad():
            oa = conv((x_src, a), ei, rel_pos=rel_pos, rel_heading=rel_heading)
            ob = conv((x_src, b), ei, rel_pos=rel_pos, rel_heading=rel_heading)
        change[residual] = float((oa - ob).norm() / oa.norm())
    assert change[False] < 0.2 < change[True], change


def test_lane_gcn_with_edge_terms_equals_dense_reference():
    """LaneGCNConv(edge_dim) against a loop: y_i = W0 x_i + sum_r sum_j (W_r x_j + U_r r_ij)."""
    from ffinet_pyg.nn import LaneGCNConv

    torch.manual_seed(0)
    n, c, r, d, e = 11, 8, 3, 4, 30
    x = torch.randn(n, c)
    ei = torch.randint(0, n, (2, e))
    rel = torch.randint(0, r, (e,))
    attr = torch.randn(e, d)
    conv = LaneGCNConv(c, r, edge_dim=d).eval()
    got = conv(x, ei, rel, attr)
    W = conv.relation_weight.view(r, c, c)
    U = conv.edge_weight.view(r, d, c)
    y = conv.center(x)
    rows = []
    for i in range(n):
        yi = y[i].clone()
        for k in (ei[1] == i).nonzero().view(-1).tolist():
            yi = yi + x[ei[0, k]] @ W[rel[k]] + attr[k] @ U[rel[k]]
        rows.append(yi)
    y = torch.stack(rows)
    want = torch.relu(x + conv.norm2(conv.out(torch.relu(conv.norm1(y)))))
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)

    # the sparse-adjacency path (one CSR product, what FFINet uses) is the same function, gradients included
    from ffinet_pyg.nn.lane_gcn import relation_adjacency

    xs = x.clone().requires_grad_(True)
    xe = x.clone().requires_grad_(True)
    sums = LaneGCNConv.sum_edge_terms(attr, ei, rel, n, r)
    fast = conv(xs, ei, rel, edge_sum=sums, adj=relation_adjacency(ei, rel, n, r))
    slow = conv(xe, ei, rel, attr)
    torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)
    (fast * torch.arange(c)).sum().backward()
    (slow * torch.arange(c)).sum().backward()
    torch.testing.assert_close(xs.grad, xe.grad, atol=1e-5, rtol=1e-5)


def test_lane_adjacency_orders_and_gradients_against_dense():
    """Both orders of LaneAdjacency.relation_product (with gradients: (S x) W; without: B (x W_cat))
    equal the dense per-relation sum, and its gradients (through the shared transpose) equal the
    dense reference's, for x and for the relation weights."""
    from ffinet_pyg.nn import LaneAdjacency

    torch.manual_seed(1)
    n, c, out, r = 13, 5, 7, 4
    pairs = torch.unique(torch.stack([torch.randint(0, n, (70,)), torch.randint(0, n, (70,)),
                                      torch.randint(0, r, (70,))]), dim=1)
    src, dst, rel = pairs
    adj = LaneAdjacency.build(torch.stack([src, dst]), rel, n, r)
    A = torch.zeros(r, n, n)
    A.index_put_((rel, dst, src), torch.ones(src.numel()), accumulate=True)   # A[r, i, j]: r-edges j -> i
    x = torch.randn(n, c, dtype=torch.float32)
    w = torch.randn(r * c, out)
    xd, wd = x.clone().requires_grad_(), w.clone().requires_grad_()
    dense = sum(A[k] @ xd @ wd[k * c:(k + 1) * c] for k in range(r))
    xs, ws = x.clone().requires_grad_(), w.clone().requires_grad_()
    fast = adj.relation_product(xs, ws)
    torch.testing.assert_close(fast, dense, atol=1e-5, rtol=1e-5)
    with torch.no_grad():
        torch.testing.assert_close(adj.relation_product(x, w), dense.detach(), atol=1e-5, rtol=1e-5)
    g = torch.randn(n, out)
    (dense * g).sum().backward()
    (fast * g).sum().backward()
    torch.testing.assert_close(xs.grad, xd.grad, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(ws.grad, wd.grad, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(adj.transposed.to_dense(), adj.matrix.to_dense().t())


def test_slot_sum_gathers_equal_the_sparse_product():
    """LaneAdjacency.slot_sum (a gather of each slot's first edge plus an index_add of the rest)
    equals S x computed densely: with many edges in a slot, a repeated edge (a CSR value of 2),
    empty slots, in float64 and bfloat16 too; a matrix of non-count weights takes the CSR product."""
    from ffinet_pyg.nn import LaneAdjacency
    from ffinet_pyg.nn.lane_gcn import relation_adjacency

    torch.manual_seed(3)
    n, c, r = 11, 6, 3
    src, dst, rel = torch.randint(0, n, (50,)), torch.randint(0, n, (50,)), torch.randint(0, r, (50,))
    src, dst, rel = torch.cat([src, src[:3]]), torch.cat([dst, dst[:3]]), torch.cat([rel, rel[:3]])  # repeats
    adj = LaneAdjacency(relation_adjacency(torch.stack([src, dst]), rel, n, r))
    assert adj.matrix.values().max() >= 2 and adj.slot_plan[1].numel() > 0
    dense = torch.zeros(n * r, n, dtype=torch.float64)
    dense.index_put_((dst * r + rel, src), torch.ones(src.numel(), dtype=torch.float64), accumulate=True)
    assert (dense.sum(1) == 0).any()                                  # some slots are empty
    x = torch.randn(n, c, dtype=torch.float64)
    torch.testing.assert_close(adj.slot_sum(x), dense @ x)
    torch.testing.assert_close(adj.slot_sum(x.float()), (dense @ x).float())
    got = adj.slot_sum(x.to(torch.bfloat16))
    assert got.dtype is torch.bfloat16
    torch.testing.assert_close(got.double(), dense @ x.to(torch.bfloat16).double(), atol=0.05, rtol=0.02)

    m = adj.matrix
    weighted = LaneAdjacency(torch.sparse_csr_tensor(m.crow_indices(), m.col_indices(), m.values() * 0.5, m.shape,
                                                         check_invariants=True))
    assert weighted.slot_plan is None
    torch.testing.assert_close(weighted.slot_sum(x.float()), (0.5 * dense @ x).float())


def test_relation_product_under_bf16_autocast_matches_float32():
    """Under bf16 autocast the relation product runs as (S x) W in bf16 (no float32 round trip of the
    [N R, C] sums), with and without gradients, and stays close to the float32 product."""
    from ffinet_pyg.nn import LaneAdjacency

    torch.manual_seed(4)
    n, c, out, r = 40, 16, 8, 5
    src, dst, rel = torch.randint(0, n, (150,)), torch.randint(0, n, (150,)), torch.randint(0, r, (150,))
    adj = LaneAdjacency.build(torch.stack([src, dst]), rel, n, r)
    x, w = torch.randn(n, c), torch.randn(r * c, out) / c ** 0.5
    with torch.no_grad():
        want = adj.relation_product(x, w)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            got = adj.relation_product(x, w)
    assert got.dtype is torch.bfloat16
    torch.testing.assert_close(got.float(), want, atol=0.1, rtol=0.05)
    xs = x.clone().requires_grad_()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = adj.relation_product(xs, w)
    y.float().sum().backward()
    xr = x.clone().requires_grad_()
    adj.relation_product(xr, w).sum().backward()
    torch.testing.assert_close(xs.grad, xr.grad, atol=0.1, rtol=0.05)


def test_relation_adjacency_sorted_fast_path_equals_merge():
    """Sorted, repeat-free edges (what scene graphs and their batches carry) take the O(E) path;
    it gives the same matrix as sorting and merging, and a repeated edge still counts twice."""
    from ffinet_pyg.nn.lane_gcn import relation_adjacency

    torch.manual_seed(0)
    n, r = 9, 4
    pairs = torch.unique(torch.stack([torch.randint(0, n, (60,)), torch.randint(0, n, (60,)),
                                      torch.randint(0, r, (60,))]), dim=1)    # (src, dst, rel), unique
    src, dst, rel = pairs
    order = torch.argsort((dst * r + rel) * n + src)
    ei_sorted, rel_sorted = torch.stack([src, dst])[:, order], rel[order]
    dense = torch.zeros(n * r, n)
    dense.index_put_((dst * r + rel, src), torch.ones(src.numel()), accumulate=True)
    fast = relation_adjacency(ei_sorted, rel_sorted, n, r)
    shuffled = torch.randperm(src.numel())
    merged = relation_adjacency(torch.stack([src, dst])[:, shuffled], rel[shuffled], n, r)
    assert torch.equal(fast.to_dense(), dense) and torch.equal(merged.to_dense(), dense)
    twice = relation_adjacency(torch.cat([ei_sorted, ei_sorted[:, :1]], 1), torch.cat([rel_sorted, rel_sorted[:1]]), n, r)
    assert twice.to_dense().sum() == src.numel() + 1


def test_isolated_node_gets_mlp1_of_mlp2():
    torch.manual_seed(0)
    x_src, x_dst, ei, rel_pos, rel_heading = random_bipartite(0)
    conv = RelativeInteraction((5, 7), 16)
    out = conv((x_src, x_dst), ei, rel_pos=rel_pos, rel_heading=rel_heading)
    torch.testing.assert_close(out[-1:], conv.update_mlp(conv.dst_mlp(x_dst[-1:])))


def test_invariant_to_permuting_sources_and_edges():
    torch.manual_seed(1)
    x_src, x_dst, ei, rel_pos, rel_heading = random_bipartite(1)
    conv = RelativeInteraction((5, 7), 16)
    out = conv((x_src, x_dst), ei, rel_pos=rel_pos, rel_heading=rel_heading)
    perm_nodes = torch.randperm(x_src.size(0))
    inverse = torch.empty_like(perm_nodes)
    inverse[perm_nodes] = torch.arange(len(perm_nodes))
    perm_edges = torch.randperm(ei.size(1))
    ei2 = torch.stack([inverse[ei[0]], ei[1]])[:, perm_edges]
    out2 = conv((x_src[perm_nodes], x_dst), ei2, rel_pos=rel_pos[perm_edges], rel_heading=rel_heading[perm_edges])
    torch.testing.assert_close(out, out2, atol=1e-5, rtol=1e-5)


def test_derives_relative_pose_from_positions_and_headings():
    torch.manual_seed(2)
    x_src, x_dst, ei, _, _ = random_bipartite(2)
    pos = (torch.randn(13, 2) * 20, torch.randn(9, 2) * 20)
    head = (torch.rand(13) * 6 - 3, torch.rand(9) * 6 - 3)
    conv = RelativeInteraction((5, 7), 16)
    rel_pos, rel_heading = relative_pose(pos[0], head[0], pos[1], head[1], ei)
    torch.testing.assert_close(conv((x_src, x_dst), ei, pos=pos, heading=head),
                               conv((x_src, x_dst), ei, rel_pos=rel_pos, rel_heading=rel_heading))
    with pytest.raises(ValueError, match="rel_pos and rel_heading, or pos and heading"):
        conv((x_src, x_dst), ei)


def test_inside_heteroconv():
    torch.manual_seed(3)
    data = HeteroData()
    data["agent"].x, data["lane"].x = torch.randn(6, 8), torch.randn(20, 12)
    e_al = torch.stack([torch.randint(0, 6, (30,)), torch.randint(0, 20, (30,))])
    e_aa = torch.stack([torch.randint(0, 6, (15,)), torch.randint(0, 6, (15,))])
    rel = {("agent", "a2l", "lane"): (torch.randn(30, 2), torch.rand(30)),
           ("agent", "a2a", "agent"): (torch.randn(15, 2), torch.rand(15))}
    convs = {("agent", "a2l", "lane"): RelativeInteraction((8, 12), 16),
             ("agent", "a2a", "agent"): RelativeInteraction(8, 16)}
    hetero = HeteroConv(convs, aggr="sum")
    edge_index_dict = {("agent", "a2l", "lane"): e_al, ("agent", "a2a", "agent"): e_aa}
    out = hetero(data.x_dict, edge_index_dict, rel_pos_dict={k: v[0] for k, v in rel.items()},
                 rel_heading_dict={k: v[1] for k, v in rel.items()})
    direct_lane = convs[("agent", "a2l", "lane")]((data["agent"].x, data["lane"].x), e_al, *rel[("agent", "a2l", "lane")])
    direct_agent = convs[("agent", "a2a", "agent")](data["agent"].x, e_aa, *rel[("agent", "a2a", "agent")])
    torch.testing.assert_close(out["lane"], direct_lane)
    torch.testing.assert_close(out["agent"], direct_agent)


class TinyGNN(torch.nn.Module):
    """Someone else's homogeneous model using the layer on a plain ``Data`` graph."""

    def __init__(self):
        super().__init__()
        self.conv1 = RelativeInteraction(4, 32)
        self.conv2 = RelativeInteraction(32, 32)
        self.head = torch.nn.Linear(32, 1)

    def forward(self, data):
        x = self.conv1(data.x, data.edge_index, pos=data.pos, heading=data.heading)
        x = self.conv2(x, data.edge_index, pos=data.pos, heading=data.heading)
        return self.head(x)


def _plain_graph():
    from torch_cluster import radius_graph

    g = torch.Generator().manual_seed(4)
    pos = torch.rand(40, 2, generator=g) * 30
    return Data(x=torch.randn(40, 4, generator=g), pos=pos, heading=torch.rand(40, generator=g) * 6 - 3,
                edge_index=radius_graph(pos, r=8.0, loop=True))


def test_homogeneous_model_trains():
    torch.manual_seed(5)
    data = _plain_graph()
    model = TinyGNN()
    target = torch.randn(40, 1)
    opt = torch.optim.Adam(model.parameters(), 1e-2)
    first = None
    for _ in range(60):
        opt.zero_grad()
        loss = torch.nn.functional.mse_loss(model(data), target)
        loss.backward()
        opt.step()
        first = first if first is not None else loss.item()
    assert loss.item() < 0.5 * first
    assert "RelativeInteraction(32, 32" in repr(model) or "RelativeInteraction((32, 32)" in repr(model)


@pytest.mark.slow
def test_torch_compile_matches_eager():
    torch.manual_seed(6)
    data = _plain_graph()
    model = TinyGNN().eval()
    eager = model(data)
    compiled = torch.compile(model)
    torch.testing.assert_close(compiled(data), eager, atol=1e-5, rtol=1e-5)
