"""LaneGCN's lane graph convolution (Liang et al., ECCV 2020) as PyG layers."""

from __future__ import annotations

from typing import Optional, Union

import torch
from torch import Tensor, nn
from torch_geometric.nn import MessagePassing
from torch_geometric.utils import scatter

from ..geometry import relative_pose
from .mlp import make_norm, reset_module


class LaneGCNConv(MessagePassing):
    r"""One LaneGCN fusion layer over multi-relational lane edges.

    .. math::
        \mathbf{y}_i = \mathbf{W}_0\mathbf{x}_i
            + \sum_{r} \mathbf{W}_r \sum_{j \in \mathcal{N}_r(i)} \mathbf{x}_j, \qquad
        \mathbf{x}'_i = \operatorname{ReLU}\big(\mathbf{x}_i
            + \operatorname{Norm}(\mathbf{W}_2\,\operatorname{ReLU}(\operatorname{Norm}(\mathbf{y}_i)))\big)

    with one weight :math:`\mathbf{W}_r` per relation (predecessor / successor at each
    dilation, left, right). With ``edge_dim > 0`` each edge also carries relative terms
    :math:`\mathbf{r}_{ij}` (for lanes: :math:`[\Delta\mathbf{p}_{ij}/s, \cos\theta_{ij},
    \sin\theta_{ij}]`, the paper's Eq. 10 :math:`\phi(\mathbf{o}_\xi, \mathbf{o}_\zeta,
    \Delta p_{\xi\zeta}, \theta_{\xi\zeta})`), and :math:`\mathbf{y}_i` gains
    :math:`\sum_r \mathbf{U}_r \sum_{j \in \mathcal{N}_r(i)} \mathbf{r}_{ij}`: the message of
    an edge is :math:`\mathbf{W}_r\mathbf{x}_j + \mathbf{U}_r\mathbf{r}_{ij}`, linear like
    LaneGCN's, so the sums :math:`\sum_j \mathbf{r}_{ij}` are computed once (one scatter of a few
    channels) and shared by every layer. It is how lane direction and
    curvature reach the lane features (a lane node's own vector is :math:`(\ell, 0)` in its frame). Messages are summed per (target, relation) with one scatter and
    the :math:`R` relation weights applied in one matrix product: since each
    :math:`\mathbf{W}_r` is linear, :math:`\sum_j \mathbf{W}_r\mathbf{x}_j =
    \mathbf{W}_r\sum_j \mathbf{x}_j`.

    Args:
        channels (int): feature size (input = output).
        num_relations (int): number of relation types :math:`R`.
        norm (str): ``"layer"``, ``"group"`` or ``"batch"``.
        edge_dim (int): width of the relative edge terms (0: LaneGCN as published).
    """

    def __init__(self, channels: int, num_relations: int, norm: str = "layer", edge_dim: int = 0) -> None:
        super().__init__(aggr="sum")
        self.channels = channels
        self.num_relations = num_relations
        self.center = nn.Linear(channels, channels, bias=False)
        self.relation_weight = nn.Parameter(torch.empty(num_relations * channels, channels))
        self.edge_dim = edge_dim
        self.edge_weight = nn.Parameter(torch.empty(num_relations * edge_dim, channels)) if edge_dim else None
        self.norm1 = make_norm(norm, channels)
        self.out = nn.Linear(channels, channels, bias=False)
        self.norm2 = make_norm(norm, channels)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        super().reset_parameters()
        reset_module(self)
        bound = 1.0 / self.channels ** 0.5          # as nn.Linear(channels, channels)
        nn.init.uniform_(self.relation_weight, -bound, bound)
        if self.edge_weight is not None:
            nn.init.uniform_(self.edge_weight, -1.0 / self.edge_dim ** 0.5, 1.0 / self.edge_dim ** 0.5)

    def forward(self, x: Tensor, edge_index: Tensor, relation: Tensor, edge_attr: Optional[Tensor] = None,
                edge_sum: Optional[Tensor] = None, adj: Union["LaneAdjacency", Tensor, None] = None) -> Tensor:
        """``edge_sum`` (:meth:`sum_edge_terms`) may replace ``edge_attr``: the relative terms only
        enter linearly, so their per-(target, relation) sums can be computed once and shared by
        every layer of a stack. ``adj`` (a :class:`LaneAdjacency`, or the CSR matrix of
        :func:`relation_adjacency`), when given, computes the same
        per-(target, relation) sums as one sparse product instead of a gather and a scatter over the
        edges: no ``[E, C]`` message tensor is made (lane graphs have tens of thousands of edges a scene)."""
        n = x.size(0)
        if adj is not None:
            if not isinstance(adj, LaneAdjacency):
                adj = LaneAdjacency(adj)
            y = self.center(x) + adj.relation_product(x, self.relation_weight)
        else:
            agg = self.propagate(edge_index, x=x, relation=relation, size=(n, n))
            y = self.center(x) + agg.view(n, -1) @ self.relation_weight
        if self.edge_weight is not None:
            if edge_sum is None:
                if edge_attr is None:
                    raise ValueError("LaneGCNConv(edge_dim > 0) needs edge_attr or edge_sum")
                edge_sum = self.sum_edge_terms(edge_attr, edge_index, relation, n, self.num_relations)
            y = y + edge_sum.to(y.dtype) @ self.edge_weight
        y = self.norm2(self.out(torch.relu(self.norm1(y))))
        return torch.relu(x + y)

    @staticmethod
    def sum_edge_terms(edge_attr: Tensor, edge_index: Tensor, relation: Tensor, num_nodes: int,
                       num_relations: int) -> Tensor:
        r""":math:`\sum_{j \in \mathcal{N}_r(i)} \mathbf{r}_{ij}` for every node and relation, ``[N, R * D]``."""
        slot = edge_index[1] * num_relations + relation
        out = scatter(edge_attr, slot, dim=0, dim_size=num_nodes * num_relations, reduce="sum")
        return out.view(num_nodes, -1)

    def message(self, x_j: Tensor) -> Tensor:
        return x_j

    def aggregate(self, inputs: Tensor, index: Tensor, relation: Tensor, dim_size: int) -> Tensor:
        slot = index * self.num_relations + relation
        return scatter(inputs, slot, dim=0, dim_size=dim_size * self.num_relations, reduce="sum")

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}({self.channels}, num_relations={self.num_relations}, "
                f"edge_dim={self.edge_dim})")


class LaneGCN(nn.Module):
    """A stack of :class:`LaneGCNConv` layers (LaneGCN's map network fusion)."""

    def __init__(self, channels: int, num_relations: int, num_layers: int, norm: str = "layer",
                 edge_dim: int = 0) -> None:
        super().__init__()
        self.layers = nn.ModuleList([LaneGCNConv(channels, num_relations, norm, edge_dim) for _ in range(num_layers)])

    def reset_parameters(self) -> None:
        for layer in self.layers:
            layer.reset_parameters()

    def forward(self, x: Tensor, edge_index: Tensor, relation: Tensor, edge_attr: Optional[Tensor] = None,
                edge_sum: Optional[Tensor] = None, adj: Union["LaneAdjacency", Tensor, None] = None) -> Tensor:
        if edge_attr is not None and edge_sum is None and self.layers and self.layers[0].edge_dim:
            edge_sum = LaneGCNConv.sum_edge_terms(edge_attr, edge_index, relation, x.size(0),
                                                  self.layers[0].num_relations)
        for layer in self.layers:
            x = layer(x, edge_index, relation, edge_sum=edge_sum, adj=adj)
        return x


class _SlotSum(torch.autograd.Function):
    r""":math:`\mathbf{S}\mathbf{x}` as gathers (:meth:`LaneAdjacency.slot_sum`), whose backward is
    :math:`\mathbf{S}^T\mathbf{g}`, one sparse product with a transpose built once and shared by every
    layer (autograd's own backward of a CSR product converts the transposed matrix again in each)."""

    @staticmethod
    def forward(ctx, x: Tensor, adj: "LaneAdjacency") -> Tensor:
        ctx.adj = adj
        return adj.slot_sum(x)

    @staticmethod
    def backward(ctx, grad: Tensor):
        # sparse products have no half-precision CPU kernels: this one runs in float32
        # (``.float()`` and ``.to`` are no-ops for a float32 gradient)
        return torch.sparse.mm(ctx.adj.transposed, grad.contiguous().float()).to(grad.dtype), None


class LaneAdjacency:
    r"""The sparse lane topology of one batch, shared by every :class:`LaneGCNConv` of a model.

    Holds :math:`\mathbf{S}` (``[N R, N]``, :func:`relation_adjacency`) and, built on first use,
    its transpose (for gradients), the same edges re-indexed by source,
    :math:`\mathbf{B}_{i,\, jR + r} = \mathbf{S}_{iR + r,\, j}` (``[N, N R]``), and the gather plan
    of :meth:`slot_sum`. :meth:`relation_product` gives
    :math:`\sum_r \mathbf{W}_r \sum_{j \in \mathcal{N}_r(i)} \mathbf{x}_j` in one of two equal orders:

    * with gradients, or in reduced precision: :math:`(\mathbf{S}\mathbf{x})\mathbf{W}`, the
      ``[N R, C]`` sums (what the weight gradient needs) made by :meth:`slot_sum`;
    * in float32 without gradients: :math:`\mathbf{B}(\mathbf{x}\mathbf{W}_{cat})`, a dense product
      then a sparse one whose output is only ``[N, C]``.

    A CSR product whose output is ``[N R, C]`` is slow on CPU (it fills, then copies, its output).
    But a lane slot (target, relation) almost always has at most one edge (on the default scenes
    80 % of the slots of a batch hold edges, 92 % of those exactly one, and none more than four),
    so :math:`\mathbf{S}\mathbf{x}` is one row gather (the first edge of every slot, a zero row for
    an empty slot) plus an ``index_add`` of the few remaining edges: 10x faster at 32 channels,
    2x at 128, and in any dtype. Products that produce ``[N, C]`` stay sparse; those have no
    half-precision CPU kernels, so they run in float32 under autocast."""

    def __init__(self, matrix: Tensor) -> None:
        self.matrix = matrix
        self.num_nodes = matrix.size(1)
        self.num_relations = matrix.size(0) // max(self.num_nodes, 1)
        self._transposed: Optional[Tensor] = None
        self._by_source: Optional[Tensor] = None
        self._plan: Optional[tuple] = None           # () once found unusable (weighted entries)

    @classmethod
    def build(cls, edge_index: Tensor, relation: Tensor, num_nodes: int, num_relations: int) -> "LaneAdjacency":
        return cls(relation_adjacency(edge_index, relation, num_nodes, num_relations))

    def _coo(self):
        m = self.matrix
        counts = m.crow_indices()[1:] - m.crow_indices()[:-1]
        rows = torch.repeat_interleave(torch.arange(m.size(0), device=m.device), counts)
        return rows, m.col_indices(), m.values()

    @staticmethod
    def _csr(rows: Tensor, cols: Tensor, values: Tensor, size) -> Tensor:
        import warnings
        key = rows * size[1] + cols
        order = torch.argsort(key)
        crow = torch.zeros(size[0] + 1, dtype=torch.long, device=rows.device)
        crow[1:] = torch.bincount(rows, minlength=size[0]).cumsum(0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            return torch.sparse_csr_tensor(crow, cols[order], values[order], size, check_invariants=False)

    @property
    def transposed(self) -> Tensor:
        r""":math:`\mathbf{S}^T`, ``[N, N R]`` CSR."""
        if self._transposed is None:
            rows, cols, values = self._coo()
            self._transposed = self._csr(cols, rows, values, (self.matrix.size(1), self.matrix.size(0)))
        return self._transposed

    @property
    def by_source(self) -> Tensor:
        r""":math:`\mathbf{B}`, ``[N, N R]`` CSR: row = target, column = source * R + relation."""
        if self._by_source is None:
            rows, cols, values = self._coo()
            r = self.num_relations
            self._by_source = self._csr(rows // r, cols * r + rows % r, values, (self.num_nodes, self.matrix.size(0)))
        return self._by_source

    @property
    def slot_plan(self):
        r"""What :meth:`slot_sum` gathers: ``(first, extra_slot, extra_source)``. ``first[s]`` is the
        source of slot ``s``'s first edge (``N``, a zero row, if it has none); the other edges of a
        slot are the pairs ``(extra_slot, extra_source)``, an entry of value :math:`v` counted
        :math:`v` times. ``None`` when the matrix holds values that are not whole counts."""
        if self._plan is None:
            m = self.matrix
            crow, cols, values = m.crow_indices(), m.col_indices(), m.values()
            counts = values.round()
            if bool(((counts != values) | (counts < 1)).any()):
                self._plan = ()
            else:
                rows, _, _ = self._coo()
                start = crow[:-1]
                nonempty = crow[1:] > start
                first = torch.full((m.size(0),), self.num_nodes, dtype=torch.long, device=m.device)
                first[nonempty] = cols[start[nonempty]]
                extra = counts.long() - (torch.arange(cols.numel(), device=m.device) == start[rows]).long()
                self._plan = (first, torch.repeat_interleave(rows, extra), torch.repeat_interleave(cols, extra))
        return self._plan or None

    def slot_sum(self, x: Tensor) -> Tensor:
        r""":math:`\mathbf{S}\mathbf{x}`, ``[N R, C]``, in ``x``'s dtype (not differentiable: :meth:`sum` is)."""
        plan = self.slot_plan
        if plan is None:                           # weighted entries: the CSR product itself
            with torch.autocast(x.device.type, enabled=False):
                return torch.sparse.mm(self.matrix, x.float()).to(x.dtype)
        first, extra_slot, extra_source = plan
        out = torch.cat([x, x.new_zeros(1, x.size(1))]).index_select(0, first)
        if extra_slot.numel():
            out.index_add_(0, extra_slot, x.index_select(0, extra_source))
        return out

    def sum(self, x: Tensor) -> Tensor:
        r""":math:`\mathbf{S}\mathbf{x}`: ``[N R, C]`` per-(target, relation) sums, differentiable in ``x``."""
        return _SlotSum.apply(x, self)

    def relation_product(self, x: Tensor, weight: Tensor) -> Tensor:
        """``[N, C_out]``: the relation-weighted neighbour sums; ``weight`` is ``[R * C, C_out]``."""
        n, c = x.shape
        grad = torch.is_grad_enabled() and (x.requires_grad or weight.requires_grad)
        dtype = x.dtype
        if torch.is_autocast_enabled(x.device.type):
            dtype = torch.get_autocast_dtype(x.device.type)
        if grad or dtype != torch.float32:
            x = x.to(dtype)                        # cast the [N, C] input, not the [N R, C] sums
            return self.sum(x).view(n, -1) @ weight.to(dtype)
        r = self.num_relations
        w_cat = weight.view(r, c, -1).permute(1, 0, 2).reshape(c, -1)          # [C, R * C_out]
        z = (x @ w_cat).view(n * r, -1)                                         # row j R + r: x_j W_r
        with torch.autocast(x.device.type, enabled=False):
            return torch.sparse.mm(self.by_source, z)


def relation_adjacency(edge_index: Tensor, relation: Tensor, num_nodes: int, num_relations: int) -> Tensor:
    r"""The lane topology as one sparse ``[N * R, N]`` CSR matrix :math:`\mathbf{S}` with
    :math:`\mathbf{S}_{iR + r,\, j}` = the number of ``r``-edges :math:`j \to i`, so that
    ``S @ x`` is :math:`\sum_{j \in \mathcal{N}_r(i)} \mathbf{x}_j` for every node and relation.
    Built once per forward pass and shared by every :class:`LaneGCNConv` of the model.

    Edges already sorted by (target, relation, source) with no repeats, as the scene graphs
    (:func:`~ffinet_pyg.data.graph.lane_topology`) and any batch of them are, give the CSR
    arrays directly in O(E); other edges are sorted and merged first."""
    import warnings

    rows = edge_index[1] * num_relations + relation
    cols = edge_index[0]
    values = torch.ones(rows.numel(), device=edge_index.device)
    size = (num_nodes * num_relations, num_nodes)
    step = rows[1:] - rows[:-1]
    with warnings.catch_warnings():       # torch calls sparse CSR "beta"; the product is long-standing
        warnings.simplefilter("ignore", UserWarning)
        if bool(((step > 0) | ((step == 0) & (cols[1:] > cols[:-1]))).all()):
            crow = torch.zeros(size[0] + 1, dtype=torch.long, device=rows.device)
            crow[1:] = torch.bincount(rows, minlength=size[0]).cumsum(0)
            return torch.sparse_csr_tensor(crow, cols, values, size, check_invariants=False)
        coo = torch.sparse_coo_tensor(torch.stack([rows, cols]), values, size, check_invariants=False).coalesce()
        return coo.to_sparse_csr()


def lane_edge_attr(pos: Tensor, heading: Tensor, edge_index: Tensor, pos_scale: float = 1.0) -> Tensor:
    r"""The relative terms :math:`[\Delta\mathbf{p}/s, \cos\theta, \sin\theta]` of lane edges,
    ``[E, 4]``: the source's position in the target's frame and their heading difference."""
    rel_pos, rel_heading = relative_pose(pos, heading, pos, heading, edge_index)
    return torch.cat([rel_pos / pos_scale, torch.cos(rel_heading)[:, None], torch.sin(rel_heading)[:, None]], -1)
