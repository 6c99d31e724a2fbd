r"""The paper's MLP blocks (Sec. III-C to III-E).

* :math:`\operatorname{MLP}^1`: two stacked blocks of Linear, Norm, ReLU (:class:`MLP1`);
* :math:`\operatorname{MLP}^2`: Linear, ReLU, Linear (:class:`MLP2`); :math:`\operatorname{MLP}^4`
  has the same form;
* :math:`\operatorname{MLP}^3`: an :math:`\operatorname{MLP}^1` block then a Linear (:class:`MLP3`).

The norm is chosen by name: ``"layer"`` (LayerNorm; for ``[N, C]`` features the same as
LaneGCN's ``GroupNorm(1, C)``), ``"group"`` (``GroupNorm(1, C)``) or ``"batch"``
(BatchNorm1d; its statistics mix the scenes of a batch), each over the last dimension of
``[..., C]`` features.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

NORMS = ("layer", "group", "batch")


class _LastDim:
    """Applies a ``[M, C]`` norm to features ``[..., C]`` of any rank, as :class:`~torch.nn.LayerNorm`
    does (the score head's ``[N, K, C]``: torch's group and batch norms would take ``K`` for the
    channels). A mixin, so parameter names, and with them checkpoints, are the norm's own."""

    def forward(self, x: Tensor) -> Tensor:
        if x.dim() == 2:
            return super().forward(x)
        return super().forward(x.reshape(-1, x.size(-1))).view(x.shape)


class GroupNorm1(_LastDim, nn.GroupNorm):
    """``GroupNorm(1, C)`` over the last dimension of ``[..., C]`` features."""

    def __init__(self, channels: int) -> None:
        super().__init__(1, channels)


class BatchNorm(_LastDim, nn.BatchNorm1d):
    """``BatchNorm1d(C)`` over the last dimension of ``[..., C]`` features (statistics over every row)."""


def make_norm(norm: str, channels: int) -> nn.Module:
    """The norm ``norm`` over the last dimension of ``[..., channels]`` features."""
    if norm == "layer":
        return nn.LayerNorm(channels)
    if norm == "group":
        return GroupNorm1(channels)
    if norm == "batch":
        return BatchNorm(channels)
    raise ValueError(f"norm must be one of {NORMS}, got {norm!r}")


class MLP1(nn.Module):
    r""":math:`\operatorname{MLP}^1`: (Linear, Norm, ReLU) twice.

    :meth:`after_first` applies everything after the first Linear, for callers that
    compute that Linear's output piecewise (see :class:`RelativeInteraction`).
    """

    def __init__(self, in_channels: int, out_channels: int, norm: str = "layer") -> None:
        super().__init__()
        self.lin1 = nn.Linear(in_channels, out_channels)
        self.norm1 = make_norm(norm, out_channels)
        self.lin2 = nn.Linear(out_channels, out_channels)
        self.norm2 = make_norm(norm, out_channels)

    def after_first(self, h: Tensor) -> Tensor:
        h = torch.relu(self.norm1(h))
        return torch.relu(self.norm2(self.lin2(h)))

    def forward(self, x: Tensor) -> Tensor:
        return self.after_first(self.lin1(x))


class MLP2(nn.Sequential):
    r""":math:`\operatorname{MLP}^2` (and :math:`\operatorname{MLP}^4`): Linear, ReLU, Linear."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__(nn.Linear(in_channels, out_channels), nn.ReLU(inplace=True),
                         nn.Linear(out_channels, out_channels))


class MLP3(nn.Module):
    r""":math:`\operatorname{MLP}^3`: an :math:`\operatorname{MLP}^1` block then a Linear."""

    def __init__(self, in_channels: int, hidden_channels: int, out_channels: int, norm: str = "layer") -> None:
        super().__init__()
        self.block = MLP1(in_channels, hidden_channels, norm)
        self.out = nn.Linear(hidden_channels, out_channels)

    def forward(self, x: Tensor) -> Tensor:
        return self.out(self.block(x))


def reset_module(module: nn.Module) -> None:
    """Reset every sub-module that has ``reset_parameters``."""
    for m in module.modules():
        if m is not module and hasattr(m, "reset_parameters"):
            m.reset_parameters()
