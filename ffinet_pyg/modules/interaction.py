r"""Observation interaction module (paper Eq. 10) and global fusion module.

.. math::
    \text{A2L}: \mathbf{o}_\xi &= \mathcal{I}(\mathbf{e}_\xi, \mathbf{e}_i, \Delta p_{\xi i}, \theta_{\xi i}),
        \ i \in G^\xi_{a2l} \\
    \text{L2L}: \mathbf{o}_\xi &= \phi(\mathbf{o}_\xi, \mathbf{o}_\zeta), \ \zeta \in G^\xi_{l2l} \\
    \text{L2A}: \mathbf{o}_i &= \mathcal{I}(\mathbf{e}_i, \mathbf{o}_\xi, \Delta p_{i\xi}, \theta_{i\xi}),
        \ \xi \in G^i_{l2a} \\
    \text{A2A}: \mathbf{o}_i &= \mathcal{I}(\mathbf{o}_i, \mathbf{o}_j, \Delta p_{ij}, \theta_{ij}),
        \ j \in G^i_{a2a}

with :math:`\mathcal{I}` the :class:`~ffinet_pyg.nn.RelativeInteraction` block and :math:`\phi`
LaneGCN. The global fusion module is the same architecture (separate weights) applied to the
observation lane features :math:`\mathbf{o}_\xi` and the cross-temporal agent features
:math:`\mathbf{f}_i`, giving :math:`\mathbf{g}_i`.
"""

from __future__ import annotations

from typing import Optional, Tuple

from torch import Tensor, nn

from ..data.graph import A2A, A2L, L2A, L2L
from ..nn.lane_gcn import LaneGCN
from ..nn.relative_interaction import RelativeInteraction


class ObservationInteraction(nn.Module):
    """A2L, L2L, L2A, A2A in that order; returns ``(agent features, lane features)``."""

    def __init__(self, hidden: int, num_relations: int, l2l_layers: int, relative: bool = True,
                 norm: str = "layer", residual: bool = False, pos_scale: float = 1.0,
                 lane_edge_dim: int = 0) -> None:
        super().__init__()
        block = dict(relative=relative, norm=norm, residual=residual, pos_scale=pos_scale)
        self.a2l = RelativeInteraction(hidden, hidden, **block)
        self.l2l = LaneGCN(hidden, num_relations, l2l_layers, norm, lane_edge_dim)
        self.l2a = RelativeInteraction(hidden, hidden, **block)
        self.a2a = RelativeInteraction(hidden, hidden, **block)

    def reset_parameters(self) -> None:
        for m in (self.a2l, self.l2l, self.l2a, self.a2a):
            m.reset_parameters()

    def forward(self, x_agent: Tensor, x_lane: Tensor, data,
                edge_sum: Optional[Tensor] = None, adj: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """``edge_sum`` and ``adj``: the lane graph's relative-term sums and sparse adjacency, as
        :class:`~ffinet_pyg.nn.LaneGCNConv` takes them (optional: the edges are used without)."""
        def edges(et):
            s = data[et]
            return dict(edge_index=s.edge_index, rel_pos=s.rel_pos, rel_heading=s.rel_heading)
        o_lane = self.a2l((x_agent, x_lane), **edges(A2L))
        o_lane = self.l2l(o_lane, data[L2L].edge_index, data[L2L].relation, edge_sum=edge_sum, adj=adj)
        o_agent = self.l2a((o_lane, x_agent), **edges(L2A))
        o_agent = self.a2a(o_agent, **edges(A2A))
        return o_agent, o_lane


class GlobalFusion(ObservationInteraction):
    r"""Global fusion: the observation interaction architecture over :math:`(\mathbf{f}_i, \mathbf{o}_\xi)`."""
