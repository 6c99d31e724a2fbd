r"""Future feedback module (paper Sec. III-D, Eq. 11-12, Table VIII).

.. math::
    \hat{\mathbf{p}}^c_i &= \operatorname{Linear}(\operatorname{MLP}^1(\mathbf{e}^v_i)), \qquad
    \mathbf{e}^f_i = \operatorname{Linear}(\operatorname{Conv}(\hat{\mathbf{p}}^c_i)) \\
    \mathbf{f}^b_i &= \mathcal{I}^{(1)}(\mathbf{o}_i, \mathbf{e}^f_j, \Delta p_{ij}, \theta_{ij}) \quad
        \text{(feedback)} \\
    \mathbf{f}^u_i &= \mathcal{I}^{(2)}(\mathbf{f}^b_i, \mathbf{f}^b_j, \Delta p_{ij}, \theta_{ij}) \quad
        \text{(future)} \\
    \mathbf{f}^f_i &= \mathcal{I}^{(3)}(\mathbf{f}^u_i, \mathbf{o}_j, \Delta p_{ij}, \theta_{ij}) \quad
        \text{(feedforward)} \\
    \mathbf{f}_i &= \mathbf{o}_i + \mathbf{f}^f_i

all over the a2a edges (the target agent itself included). The initial trajectory
:math:`\hat{\mathbf{p}}^c_i` is in the agent frame; the future encoder (the trajectory encoder's
structure) reads its step vectors. As in the final predictor, the Linear gives step vectors and
:math:`\hat{\mathbf{p}}^c_i` is their running sum; with ``trajectory_points`` it is a cubic B-spline of that many
control points instead (:class:`~ffinet_pyg.nn.trajectory_basis.TrajectoryBasis`). Ablations (Table VIII) drop interactions from the end of the
chain: with only feedback, :math:`\mathbf{f}_i = \mathbf{o}_i + \mathbf{f}^b_i`; with feedback and
future, :math:`\mathbf{f}_i = \mathbf{o}_i + \mathbf{f}^u_i`. A chain whose interaction is off
passes its input on unchanged. With residual blocks (``interaction_residual``) each block already
adds its target, so the chain's output :math:`\mathbf{o}_i + \mathcal{I}^{(1)} + \mathcal{I}^{(2)} +
\mathcal{I}^{(3)}` is :math:`\mathbf{f}_i` itself: :math:`\mathbf{o}_i` counts once.
"""

from __future__ import annotations

from typing import Optional, Sequence, Tuple

import torch
from torch import Tensor, nn

from ..data.graph import A2A
from ..nn.mlp import MLP1
from ..nn.relative_interaction import RelativeInteraction
from ..nn.trajectory_basis import TrajectoryBasis
from .encoders import ACTOR_CHANNELS, TrajectoryEncoder


class FutureFeedback(nn.Module):
    """Returns ``(f_i, initial trajectory [N, T_p, 2])``."""

    def __init__(self, hidden: int, num_future_steps: int, feedback: bool = True, future: bool = True,
                 feedforward: bool = True, relative: bool = True, norm: str = "layer", residual: bool = False,
                 pos_scale: float = 1.0, actor_channels: Sequence[int] = ACTOR_CHANNELS,
                 trajectory_points: int = 0, rest_start: bool = False) -> None:
        super().__init__()
        self.num_future_steps = num_future_steps
        # trajectory_points > 0: a B-spline of that many control points (nn/trajectory_basis.py)
        self.basis = (TrajectoryBasis(num_future_steps, trajectory_points, rest_start=rest_start)
                      if trajectory_points else None)
        outputs = self.basis.num_free if trajectory_points else num_future_steps
        self.initial = nn.Sequential(MLP1(hidden, hidden, norm), nn.Linear(hidden, 2 * outputs))
        self.future_encoder = TrajectoryEncoder(2, num_future_steps, hidden, actor_channels)
        block = dict(relative=relative, norm=norm, residual=residual, pos_scale=pos_scale)
        self.feedback = RelativeInteraction(hidden, hidden, **block) if feedback else None
        self.future = RelativeInteraction(hidden, hidden, **block) if future else None
        self.feedforward = RelativeInteraction(hidden, hidden, **block) if feedforward else None
        self.residual = residual and any(m is not None for m in (self.feedback, self.future, self.feedforward))

    def initial_prediction(self, e_v: Tensor) -> Tensor:
        # the running sum in float32 whatever the model's dtype (positions reach tens of metres)
        if self.basis is not None:
            return self.basis(self.initial(e_v).float().view(-1, self.basis.num_free, 2))
        return self.initial(e_v).float().view(-1, self.num_future_steps, 2).cumsum(1)

    def forward(self, e_v: Tensor, o: Tensor, data, anchor: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """``anchor [N, T_p, 2]`` (optional): a rollout the initial prediction is a residual on
        (``modules/predictor.py``)."""
        init = self.initial_prediction(e_v)
        if anchor is not None:
            init = init + anchor
        steps = torch.diff(init, dim=1, prepend=init.new_zeros(init.size(0), 1, 2))
        e_f = self.future_encoder(steps)
        s = data[A2A]
        edges = dict(edge_index=s.edge_index, rel_pos=s.rel_pos, rel_heading=s.rel_heading)
        h = o
        if self.feedback is not None:
            h = self.feedback((e_f, o), **edges)              # f^b: targets o_i, sources e^f_j
        if self.future is not None:
            h = self.future(h, **edges)                       # f^u
        if self.feedforward is not None:
            h = self.feedforward((o, h), **edges)             # f^f: targets f^u_i, sources o_j
        if self.residual:
            # residual blocks already carry o_i through the chain (h = o + I1 + I2 + I3): adding it
            # again would give 2 o_i
            return h, init
        return o + h, init
