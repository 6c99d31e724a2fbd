r"""Trajectories from a few control points: a fixed clamped B-spline basis.

A head that outputs all :math:`T_p` positions (or step vectors) of a trajectory is free to make
them zig-zag: nothing ties step :math:`t` to step :math:`t+1` but what training teaches. With
:math:`C` learned control points :math:`\mathbf{c}_1..\mathbf{c}_C` and the agent's current
position (the origin of its frame) as :math:`\mathbf{c}_0`,

.. math::
    \hat{\mathbf{p}}^t = \sum_{j=1}^{C} B_{j,d}(\tau_t)\, \mathbf{c}_j, \qquad
    \tau_t = t / T_p, \quad t = 1..T_p,

with :math:`B_{j,d}` the clamped uniform B-spline basis of degree :math:`d` (3: cubic) over the
:math:`C + 1` control points. The curve is :math:`C^{d-1}`-smooth, starts at the current position
(:math:`B_{0,d}(0) = 1`, so :math:`\mathbf{c}_0` carries no parameter) and ends at
:math:`\mathbf{c}_C`. The basis is a constant ``[T_p, C]`` matrix: a fixed linear map after the
head's last Linear, as the step-vector running sum it replaces.

The head does not output the control points themselves but their increments, in metres a
*step*: :math:`\mathbf{c}_j = \sum_{i \le j} T_p (\xi_i - \xi_{i-1})\, \mathbf{u}_i`, with
:math:`\xi_j` the Greville abscissae of the knots (:func:`greville`). Equal increments
:math:`\mathbf{u}` then give exactly the constant-velocity trajectory :math:`\hat{\mathbf{p}}^t = t\,
\mathbf{u}`, and the outputs have the size a step vector has (about 1 m at 36 km/h), the scale at
which the step-vector head learns quickly (``modules/predictor.py``), instead of tens of metres.

With ``rest_start`` the first increment is fixed at zero, :math:`\mathbf{u}_1 = 0` (the head gives
the other :math:`C - 1`): the curve leaves the origin with zero velocity,
:math:`\dot{\hat{\mathbf{p}}}(0) \propto \mathbf{c}_1 - \mathbf{c}_0 = 0`. A *residual* on an anchor
that starts at the agent's current velocity then keeps that velocity at :math:`t = 0`, and departs
from the anchor only quadratically in time at first.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn


def clamped_knots(num_points: int, degree: int) -> np.ndarray:
    """The clamped uniform knot vector of ``num_points`` control points (``num_points + degree + 1`` knots)."""
    if num_points < degree + 1:
        raise ValueError(f"a degree-{degree} B-spline needs at least {degree + 1} control points, got {num_points}")
    inner = num_points - degree - 1
    return np.concatenate([np.zeros(degree + 1), np.linspace(0.0, 1.0, inner + 2)[1:-1], np.ones(degree + 1)])


def greville(num_points: int, degree: int) -> np.ndarray:
    """Greville abscissae ``[num_points]``: control point ``j`` at the mean of knots ``j+1..j+degree``.
    Control points there give the straight line ``p(tau) = tau`` (B-splines reproduce linear functions)."""
    knots = clamped_knots(num_points, degree)
    return np.array([knots[j + 1:j + degree + 1].mean() for j in range(num_points)])


def bspline_basis(num_points: int, degree: int, tau: np.ndarray) -> np.ndarray:
    """Clamped uniform B-spline basis ``[len(tau), num_points]`` (Cox-de Boor), ``tau`` in [0, 1]."""
    knots = clamped_knots(num_points, degree)
    tau = np.asarray(tau, dtype=np.float64)
    spans = len(knots) - 1
    n = np.zeros((len(tau), spans))
    for i in range(spans):
        n[:, i] = (knots[i] <= tau) & (tau < knots[i + 1])
    last = np.flatnonzero(knots[:-1] < knots[1:])[-1]      # tau == 1 belongs to the last non-empty span
    n[tau >= 1.0, :] = 0.0
    n[tau >= 1.0, last] = 1.0
    for k in range(1, degree + 1):
        nxt = np.zeros((len(tau), spans - k))
        for i in range(spans - k):
            a = knots[i + k] - knots[i]
            b = knots[i + k + 1] - knots[i + 1]
            if a > 0:
                nxt[:, i] += (tau - knots[i]) / a * n[:, i]
            if b > 0:
                nxt[:, i] += (knots[i + k + 1] - tau) / b * n[:, i + 1]
        n = nxt
    return n[:, :num_points]


class TrajectoryBasis(nn.Module):
    r"""Maps ``C`` control points ``[..., C, 2]`` to ``T_p`` positions ``[..., T_p, 2]``
    (module docstring); the current position is the fixed control point :math:`\mathbf{c}_0 = 0`."""

    def __init__(self, num_future_steps: int, num_points: int, degree: int = 3, rest_start: bool = False) -> None:
        super().__init__()
        self.num_future_steps, self.num_points, self.degree = num_future_steps, num_points, degree
        self.rest_start = rest_start
        #: increments a head gives: ``num_points``, one fewer with ``rest_start`` (u_1 = 0)
        self.num_free = num_points - int(rest_start)
        tau = np.arange(1, num_future_steps + 1) / num_future_steps
        full = bspline_basis(num_points + 1, degree, tau)           # [T_p, C + 1], column 0: the origin
        self.register_buffer("basis", torch.as_tensor(full[:, 1:], dtype=torch.float32), persistent=False)
        spacing = num_future_steps * np.diff(greville(num_points + 1, degree))          # [C] steps a point
        self.register_buffer("spacing", torch.as_tensor(spacing, dtype=torch.float32)[:, None], persistent=False)
        # least-squares projection onto the basis' span: P = B (B^T B)^-1 B^T, [T_p, T_p]
        proj = full[:, 1:] @ np.linalg.pinv(full[:, 1:])
        self.register_buffer("projection", torch.as_tensor(proj, dtype=torch.float32), persistent=False)

    def forward(self, increments: Tensor) -> Tensor:
        """``increments [..., C, 2]`` (metres a step, module docstring; ``[..., C - 1, 2]`` with
        ``rest_start``, u_1 = 0 prepended) -> positions ``[..., T_p, 2]``."""
        if self.rest_start:
            increments = torch.cat([increments.new_zeros(*increments.shape[:-2], 1, 2), increments], -2)
        # float32 whatever the model's dtype (a bf16 cast model casts these buffers too): positions
        # reach tens of metres
        points = (increments.float() * self.spacing.float()).cumsum(-2)
        return torch.einsum("tc,...cd->...td", self.basis.float(), points)

    def project(self, positions: Tensor) -> Tensor:
        """The curve of the basis nearest to ``positions [..., T_p, 2]`` (least squares over the
        ``T_p`` positions, the origin fixed): smooth, and the positions themselves where they lie
        in the span."""
        return torch.einsum("ts,...sd->...td", self.projection.float(), positions.float())

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}(num_future_steps={self.num_future_steps}, "
                f"num_points={self.num_points}, degree={self.degree}"
                + (", rest_start=True)" if self.rest_start else ")"))


__all__ = ["TrajectoryBasis", "bspline_basis", "clamped_knots", "greville"]
