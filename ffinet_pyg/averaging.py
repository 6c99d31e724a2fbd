r"""An exponential moving average of a model's weights (Polyak averaging), for training.

After optimiser step :math:`n` (counted from 1) every floating-point parameter and buffer of the
average moves towards the trained model's:

.. math::
    \bar\theta_n = \beta_n\,\bar\theta_{n-1} + (1 - \beta_n)\,\theta_n, \qquad
    \beta_n = \min\!\Big(\beta, \frac{1 + n}{10 + n}\Big),

so the first steps are taken almost whole (:math:`\beta_1 = 2/11`) and the average never holds
on to the random initialisation; while :math:`(1 + n)/(10 + n) < \beta` it spans roughly the last
:math:`n / 9` steps, later the last :math:`1 / (1 - \beta)`. Integer buffers are copied. The
average is a model of its own (same class, same config), so evaluation, checkpoints and
prediction treat it like any other: ``train`` validates and selects it, and writes it as a
checkpoint's ``model`` (``config.FFINetConfig.ema_decay``).
"""

from __future__ import annotations

import copy
from typing import Dict, List, Optional, Tuple

import torch
from torch import Tensor, nn


def ema_factor(decay: float, step: int) -> float:
    r""":math:`\beta_n` of the module docstring for step ``n = step`` (1-based)."""
    return min(decay, (1.0 + step) / (10.0 + step))


class WeightAverage:
    """The moving average of ``model``'s weights, kept in a copy of it (``.model``, no gradients)."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"decay must be in (0, 1), got {decay}")
        self.decay = decay
        self.model = copy.deepcopy(model)
        self.model.requires_grad_(False)
        self.model.eval()
        self._source: Optional[nn.Module] = None
        self._floats: Tuple[List[Tensor], List[Tensor]] = ([], [])
        self._others: List[Tuple[Tensor, Tensor]] = []

    def _pair_with(self, model: nn.Module) -> None:
        """Match the average's tensors to ``model``'s by name, once per source model (their tensors
        are updated in place by the optimiser and by ``load_state_dict``, so the pairs stay valid)."""
        mine = {**dict(self.model.named_parameters()), **dict(self.model.named_buffers())}
        theirs = {**dict(model.named_parameters()), **dict(model.named_buffers())}
        floats = [(a, theirs[k]) for k, a in mine.items() if a.is_floating_point()]
        self._floats = ([a for a, _ in floats], [b for _, b in floats])
        self._others = [(a, theirs[k]) for k, a in mine.items() if not a.is_floating_point()]
        self._source = model

    @torch.no_grad()
    def update(self, model: nn.Module, step: int) -> None:
        """Fold in ``model``'s weights after optimiser step ``step`` (1-based)."""
        if model is not self._source:
            self._pair_with(model)
        avg, new = self._floats
        if avg:
            torch._foreach_lerp_(avg, [b.detach().to(a.dtype) for a, b in zip(avg, new)],
                                 1.0 - ema_factor(self.decay, step))
        for a, b in self._others:                 # integer buffers (counters) are copied
            a.copy_(b)

    def state_dict(self) -> Dict[str, Tensor]:
        return self.model.state_dict()

    def load_state_dict(self, state: Dict[str, Tensor]) -> None:
        self.model.load_state_dict(state)
