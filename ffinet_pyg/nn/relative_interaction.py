"""The relative interaction block of FFINet (paper Eq. 7) as a PyG layer."""

from __future__ import annotations

from typing import Optional, Tuple, Union

import torch
from torch import Tensor
from torch_geometric.nn import MessagePassing
from torch_geometric.typing import Adj, PairTensor

from ..geometry import relative_pose
from .mlp import MLP1, MLP2, reset_module


class RelativeInteraction(MessagePassing):
    r"""The relative interaction block :math:`\mathcal{I}` of FFINet (Kang et al., Eq. 7).

    For a target node :math:`i` with features :math:`\mathbf{e}_i` and source nodes
    :math:`j \in \mathcal{N}(i)` with features :math:`\mathbf{e}_j`, relative position
    :math:`\Delta\mathbf{p}_{ij}` (in :math:`i`'s frame) and relative heading
    :math:`\Delta\theta_{ij}`:

    .. math::
        \mathbf{e}_{ij} &= \operatorname{ReLU}\big(\operatorname{MLP}^2(\Delta\mathbf{p}_{ij})
            + \operatorname{MLP}^2(\cos\Delta\theta_{ij}, \sin\Delta\theta_{ij})\big)

        \mathbf{o}_{ij} &= \operatorname{MLP}^1\big([\mathbf{e}_{ij},
            \operatorname{MLP}^2(\mathbf{e}_i), \mathbf{e}_j]\big)

        \mathbf{o}_i &= \operatorname{MLP}^1\Big(\operatorname{MLP}^2(\mathbf{e}_i)
            + \sum_{j \in \mathcal{N}(i)} \mathbf{o}_{ij}\Big)
            \;\big[+\,\mathbf{e}_i \text{ with } \texttt{residual}\big]

    :math:`\Delta\mathbf{p}_{ij}` enters :math:`\operatorname{MLP}^2` divided by ``pos_scale``
    (the paper: 1, raw metres).

    Aggregation is a scatter-sum. :math:`\operatorname{MLP}^2(\mathbf{e}_i)` is computed once
    per target node, and the first Linear of the message :math:`\operatorname{MLP}^1` is split
    by its three inputs so that only the edge part is computed per edge (the same function,
    fewer FLOPs). An isolated target gets :math:`\operatorname{MLP}^1(\operatorname{MLP}^2(\mathbf{e}_i))`.

    Args:
        in_channels (int or tuple): size of each input; a tuple ``(src, dst)`` for bipartite
            graphs whose two node sets have different widths.
        out_channels (int): size of each output (and of the hidden layers).
        relative (bool): use the relative information :math:`(\Delta\mathbf{p}, \Delta\theta)`;
            ``False`` drops the edge embedding (the "w/o relatives" ablation, paper Table VI)
            and the message becomes :math:`\operatorname{MLP}^1([\operatorname{MLP}^2(\mathbf{e}_i),
            \mathbf{e}_j])`.
        norm (str): the norm of the :math:`\operatorname{MLP}^1` blocks (``"layer"``,
            ``"group"`` or ``"batch"``).
        residual (bool): add the target's input :math:`\mathbf{e}_i` to the output (needs
            ``dst`` width = ``out_channels``). The paper has none; with tens of neighbours the
            summed messages then outweigh :math:`\operatorname{MLP}^2(\mathbf{e}_i)` inside the update
            and the output says little about the target itself.
        pos_scale (float): length (in the units of ``rel_pos``) that :math:`\Delta\mathbf{p}`
            is divided by before :math:`\operatorname{MLP}^2`, so that it arrives at unit scale.
        **kwargs: passed to :class:`torch_geometric.nn.conv.MessagePassing`.

    Shapes:
        - **input:** node features :math:`(|\mathcal{V}|, F)` or
          :math:`((|\mathcal{V}_s|, F_s), (|\mathcal{V}_t|, F_t))`, edge indices :math:`(2, |\mathcal{E}|)`,
          and either ``rel_pos`` :math:`(|\mathcal{E}|, 2)` and ``rel_heading`` :math:`(|\mathcal{E}|)`,
          or ``pos`` / ``heading`` (tensors or ``(src, dst)`` pairs) from which they are derived
        - **output:** target node features :math:`(|\mathcal{V}_t|, F_{out})`

    Example:
        >>> conv = RelativeInteraction((64, 128), 128)
        >>> out = conv((x_agent, x_lane), edge_index, pos=(p_agent, p_lane),
        ...            heading=(h_agent, h_lane))
    """

    def __init__(self, in_channels: Union[int, Tuple[int, int]], out_channels: int, relative: bool = True,
                 norm: str = "layer", residual: bool = False, pos_scale: float = 1.0, **kwargs) -> None:
        kwargs.setdefault("aggr", "sum")
        super().__init__(**kwargs)
        if isinstance(in_channels, int):
            in_channels = (in_channels, in_channels)
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.relative = relative
        self.norm = norm
        self.residual = residual
        self.pos_scale = float(pos_scale)
        src_channels, dst_channels = in_channels
        if residual and dst_channels != out_channels:
            raise ValueError(f"residual needs the target width ({dst_channels}) to equal out_channels "
                             f"({out_channels})")
        if relative:
            self.pos_mlp = MLP2(2, out_channels)        # MLP^2(Δp)
            self.angle_mlp = MLP2(2, out_channels)      # MLP^2(cos Δθ, sin Δθ)
        self.dst_mlp = MLP2(dst_channels, out_channels)  # MLP^2(e_i)
        edge_channels = out_channels if relative else 0
        self.message_mlp = MLP1(edge_channels + out_channels + src_channels, out_channels, norm)
        self.update_mlp = MLP1(out_channels, out_channels, norm)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        super().reset_parameters()
        reset_module(self)

    def forward(self, x: Union[Tensor, PairTensor], edge_index: Adj, rel_pos: Optional[Tensor] = None,
                rel_heading: Optional[Tensor] = None, pos: Optional[Union[Tensor, PairTensor]] = None,
                heading: Optional[Union[Tensor, PairTensor]] = None) -> Tensor:
        if isinstance(x, Tensor):
            x = (x, x)
        x_src, x_dst = x
        edge_attr: Optional[Tensor] = None
        if self.relative:
            if rel_pos is None or rel_heading is None:
                if pos is None or heading is None:
                    raise ValueError("RelativeInteraction needs rel_pos and rel_heading, or pos and heading")
                pos_pair = (pos, pos) if isinstance(pos, Tensor) else pos
                head_pair = (heading, heading) if isinstance(heading, Tensor) else heading
                rel_pos, rel_heading = relative_pose(pos_pair[0], head_pair[0], pos_pair[1], head_pair[1],
                                                     edge_index)
            angle = torch.stack([torch.cos(rel_heading), torch.sin(rel_heading)], -1)
            if self.pos_scale != 1.0:
                rel_pos = rel_pos / self.pos_scale
            dtype = self.dst_mlp[0].weight.dtype        # geometry in float32, cast once it is relative
            edge_attr = torch.relu(self.pos_mlp(rel_pos.to(dtype)) + self.angle_mlp(angle.to(dtype)))

        h_dst = self.dst_mlp(x_dst)                                 # MLP^2(e_i), once per node
        # First Linear of the message MLP^1, split by input: [edge | MLP^2(e_i) | e_j].
        first = self.message_mlp.lin1
        e_ch, h_ch = (self.out_channels if self.relative else 0), self.out_channels
        w_edge, w_dst, w_src = first.weight.split([e_ch, h_ch, x_src.size(-1)], dim=1)
        pre_dst = h_dst @ w_dst.t() + first.bias
        pre_src = x_src @ w_src.t()
        pre_edge = edge_attr @ w_edge.t() if edge_attr is not None else None
        aggr = self.propagate(edge_index, pre_src=(pre_src, None), pre_dst=(None, pre_dst),
                              pre_edge=pre_edge, size=(x_src.size(0), x_dst.size(0)))
        out = self.update_mlp(h_dst + aggr)
        return out + x_dst if self.residual else out

    def message(self, pre_src_j: Tensor, pre_dst_i: Tensor, pre_edge: Optional[Tensor]) -> Tensor:
        h = pre_src_j + pre_dst_i
        if pre_edge is not None:
            h = h + pre_edge
        return self.message_mlp.after_first(h)

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}({self.in_channels}, {self.out_channels}, "
                f"relative={self.relative}, norm={self.norm!r}, residual={self.residual}, "
                f"pos_scale={self.pos_scale:g})")
