r"""Spatial-temporal encoding (paper Sec. III-C).

* :class:`TrajectoryEncoder`: :math:`\mathbf{e}^v_i = \operatorname{Linear}(\operatorname{Conv}([\mathbf{z}^t_i,
  \mathbf{a}_i]^T_{t=1}))` (Eq. 2): LaneGCN's ActorNet (a multi-scale residual 1D CNN with a
  feature pyramid) over the agent-frame position vectors and their padding mask, then one Linear
  over the whole time axis. The future encoder reuses it on the initial predictions.
* :class:`LaneVectorEncoder`: :math:`\mathbf{e}^v_\xi = \operatorname{LaneGCN}([\mathbf{z}^k_\xi,
  \mathbf{a}_\xi])` (Eq. 3): the lane node vector and embedded attributes, then LaneGCN layers
  over the lane topology.
* Current position encoders are :class:`~ffinet_pyg.nn.MLP1` blocks on :math:`\mathbf{p}^T_i` and
  :math:`\mathbf{p}^{k,c}_\xi` (Eq. 4).

Norm layers inside the 1D CNN are ``GroupNorm(1, C)`` as in LaneGCN (it normalizes each agent's
whole sequence, so batching never mixes agents).

The 1D CNN holds a sequence as a one-row image in channels-last memory, ``[N, C, 1, L]`` with the
channels innermost, and convolves with ``conv2d`` and a ``1 x k`` kernel: the same function and the
same ``nn.Conv1d`` parameters, but with oneDNN's 1D convolution in the ``[N, C, L]`` layout the
encoder ran 1.2-1.4x slower on CPU, forward and backward (measured 2026-12-15 with
``benchmarks/train_throughput.py``; the figures are in git history).
"""

from __future__ import annotations

from typing import Optional, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..data.av2_reader import LANE_MARK_TYPES, LANE_TYPES
from ..nn.lane_gcn import LaneGCN
from ..nn.mlp import make_norm


#: LaneGCN's ActorNet pyramid channels (``FFINetConfig.actor_channels``' default).
ACTOR_CHANNELS = (32, 64, 128)


def as_rows(seq: Tensor) -> Tensor:
    """``[N, L, C]`` sequences -> ``[N, C, 1, L]`` one-row images in channels-last memory."""
    return seq.transpose(1, 2).unsqueeze(2).contiguous(memory_format=torch.channels_last)


class Conv1dBlock(nn.Module):
    """Conv1d (no bias) + GroupNorm(1) + optional ReLU, LaneGCN's ``Conv1d``, on ``[N, C, 1, L]``
    one-row images (:func:`as_rows`)."""

    def __init__(self, c_in: int, c_out: int, kernel: int = 3, stride: int = 1, act: bool = True) -> None:
        super().__init__()
        self.conv = nn.Conv1d(c_in, c_out, kernel, stride=stride, padding=(kernel - 1) // 2, bias=False)
        self.norm = nn.GroupNorm(1, c_out)
        self.act = act

    def forward(self, x: Tensor) -> Tensor:
        conv = self.conv
        stride = conv.stride[0]
        if conv.kernel_size[0] == 1 and stride > 1:
            # a strided 1x1 conv is a pointwise conv of every stride-th step. Written that way because
            # torch 2.13's oneDNN backward of the strided 1x1 conv on channels-last rows corrupts the
            # heap on an AVX-512 AMD EPYC (Zen 5) with 2 threads, an odd batch and <= 8 input channels
            # (the process aborts; tested in tests/test_model.py, the ActorNet reference)
            x, stride = x[..., ::stride], 1
        x = F.conv2d(x, conv.weight.unsqueeze(2), stride=(1, stride), padding=(0, conv.padding[0]))
        x = self.norm(x)
        return torch.relu(x) if self.act else x


class Res1d(nn.Module):
    """LaneGCN's residual 1D conv block (on ``[N, C, 1, L]`` one-row images)."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = Conv1dBlock(c_in, c_out, 3, stride)
        self.conv2 = Conv1dBlock(c_out, c_out, 3, 1, act=False)
        self.down = (Conv1dBlock(c_in, c_out, 1, stride, act=False)
                     if stride != 1 or c_in != c_out else None)

    def forward(self, x: Tensor) -> Tensor:
        res = x if self.down is None else self.down(x)
        return torch.relu(self.conv2(self.conv1(x)) + res)


class TrajectoryEncoder(nn.Module):
    r"""Multi-scale 1D CNN over a sequence, then a Linear over time (Eq. 2).

    Args:
        in_channels: channels per step (3 for :math:`[\mathbf{z}^t, a^t]`).
        num_steps: sequence length (``T - 1`` vectors; ``T_p`` for the future encoder).
        hidden: output size.
        scales: channels of the pyramid levels (LaneGCN: 32, 64, 128); each level after the
            first halves the time resolution.
    """

    def __init__(self, in_channels: int, num_steps: int, hidden: int = 128,
                 scales: Sequence[int] = ACTOR_CHANNELS) -> None:
        super().__init__()
        self.num_steps = num_steps
        groups, c = [], in_channels
        for i, c_out in enumerate(scales):
            stride = 1 if i == 0 else 2
            groups.append(nn.Sequential(Res1d(c, c_out, stride), Res1d(c_out, c_out)))
            c = c_out
        self.groups = nn.ModuleList(groups)
        self.lateral = nn.ModuleList([Conv1dBlock(c_out, hidden, 3, act=False) for c_out in scales])
        self.output = Res1d(hidden, hidden)
        self.temporal = nn.Linear(hidden * num_steps, hidden)   # "a linear layer over time"

    def reset_parameters(self) -> None:
        for m in self.modules():
            if m is not self and hasattr(m, "reset_parameters"):
                m.reset_parameters()

    def forward(self, seq: Tensor) -> Tensor:
        """``seq``: ``[N, num_steps, in_channels]`` -> ``[N, hidden]``."""
        x = as_rows(seq.to(self.temporal.weight.dtype))        # [N, in_channels, 1, num_steps]
        levels = []
        for group in self.groups:
            x = group(x)
            levels.append(x)
        out = self.lateral[-1](levels[-1])
        for i in range(len(levels) - 2, -1, -1):
            # linear interpolation along time (the single row keeps its place)
            out = F.interpolate(out, size=(1, levels[i].size(-1)), mode="bilinear", align_corners=False)
            out = out + self.lateral[i](levels[i])
        out = self.output(out)                                 # [N, hidden, 1, num_steps]
        return self.temporal(out.flatten(1))                   # flattened as (channel, step)


class LaneVectorEncoder(nn.Module):
    r"""Lane node vectors and attributes, then LaneGCN over the topology (Eq. 3).

    Attributes embedded and summed with the vector feature: lane type, intersection flag,
    left and right mark types, and the derived turn direction (none / left / right).
    """

    def __init__(self, hidden: int, num_relations: int, num_layers: int, norm: str = "layer",
                 edge_dim: int = 0) -> None:
        super().__init__()
        self.vector = nn.Sequential(nn.Linear(2, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, hidden, bias=False),
                                    make_norm(norm, hidden))
        self.lane_type = nn.Embedding(len(LANE_TYPES), hidden)
        self.intersection = nn.Embedding(2, hidden)
        self.left_mark = nn.Embedding(len(LANE_MARK_TYPES), hidden)
        self.right_mark = nn.Embedding(len(LANE_MARK_TYPES), hidden)
        self.turn = nn.Embedding(3, hidden)
        self.gcn = LaneGCN(hidden, num_relations, num_layers, norm, edge_dim)

    def reset_parameters(self) -> None:
        for m in self.modules():
            if m is not self and hasattr(m, "reset_parameters"):
                m.reset_parameters()

    def forward(self, lane, edge_index: Tensor, relation: Tensor, edge_sum: Optional[Tensor] = None,
                adj: Optional[Tensor] = None) -> Tensor:
        x = (self.vector(lane.x.to(self.lane_type.weight.dtype)) + self.lane_type(lane.lane_type) + self.intersection(lane.is_intersection.long())
             + self.left_mark(lane.left_mark) + self.right_mark(lane.right_mark) + self.turn(lane.turn))
        return self.gcn(torch.relu(x), edge_index, relation, edge_sum=edge_sum, adj=adj)
