r"""Final predictor (paper Eq. 13).

.. math::
    \hat{\mathbf{p}}^k_i = \operatorname{MLP}^3_k(\mathbf{g}_i), \qquad
    s^k_i = \operatorname{MLP}^3([\operatorname{MLP}^4(\hat{\mathbf{p}}^{k,T_p}_i), \mathbf{g}_i])

:math:`K` regression branches, one score per mode from the mode's endpoint and the agent
feature. Trajectories are in the agent frame. As in LaneGCN's score head, the endpoints enter
the score detached, so the classification loss does not move the trajectories. They are divided
by ``endpoint_scale`` first (the paper: 1, raw metres, which reach hundreds of times the
variance of the :math:`\mathbf{g}_i` half of the score input). With ``input_norm``, a Norm
on :math:`\mathbf{g}_i` comes first (the residual interaction blocks let its scale grow with depth).

Each branch's final Linear gives the trajectory's *step vectors* and the positions are their
running sum (the decomposition's own position-vector form, Sec. III-B). A running sum is a fixed
invertible linear map after the Linear, so the function class and parameter count are the
paper's; it only changes the optimization geometry: a step's error reaches every earlier step
vector, and the model learns displacements of tens of metres in a few hundred steps instead of
thousands (measured: 2 epochs on 8 synthetic scenes, loss 46.7 -> 31.4 with it, 46.0 -> 45.1
without, lr 1e-3).

With ``trajectory_points`` C > 0 (the default; the paper's step vectors are 0) each branch gives
C control-point increments instead and the trajectory is the cubic B-spline through the current
position and those points (:class:`~ffinet_pyg.nn.trajectory_basis.TrajectoryBasis`): smooth by
construction, where 60 free step vectors let a mode zig-zag (measured on real scenes: an RMS
acceleration of 68 m/s^2 along the first-ranked mode against 2 m/s^2 in the ground truth).

With ``trajectory_anchor = "constant_velocity"`` every trajectory is a residual on the agent's
own constant-velocity rollout (:func:`constant_velocity_anchor`),

.. math::
    \hat{\mathbf{p}}^{k,t}_i = t\,\bar{\mathbf{z}}_i + \Delta\hat{\mathbf{p}}^{k,t}_i, \qquad
    \bar{\mathbf{z}}_i = \frac{\sum_{t > T-1-W} a^t_i \mathbf{z}^t_i}{\max(1, \sum_{t > T-1-W} a^t_i)},

the mean of the last :math:`W_i` observed step vectors in the agent frame (zero for an agent seen
at the current step only): :math:`W_i` = ``anchor_window`` (1: the last step, the velocity constant
velocity extrapolates), or ``pedestrian_anchor_window`` (10) for a pedestrian, whose step vectors
swing with its gait, and never more than the track's age less ``anchor_startup_steps`` (15; at
least 1), since a tracker's first 1.5 s of a track under-report its speed (:func:`anchor_windows`).
The heads then learn how agents *depart* from their kinematics; an agent whose features say little
keeps its own speed and course instead of the average behaviour of the training data. Linear in :math:`t`, the rollout lies in the B-spline's
span, so the function class is unchanged.

With ``trajectory_anchor = "lane_paths"`` mode :math:`k` is a residual on the :math:`k`-th lane
path of the ``lane-paths`` heuristic (:func:`lane_path_anchor`), and the initial prediction one on
its first (the lane-following path),

.. math::
    \hat{\mathbf{p}}^{k,t}_i = \mathbf{a}^{k,t}_i + \Delta\hat{\mathbf{p}}^{k,t}_i, \qquad
    \hat{\mathbf{p}}^{c,t}_i = \mathbf{a}^{1,t}_i + \Delta\hat{\mathbf{p}}^{c,t}_i,

where :math:`\mathbf{a}^k_i` walks the agent's :math:`k`-th distinct lane path (farthest
endpoints first, then the same paths at 0.8x, 1.2x, ... the speed; constant velocity without a
matching lane, and for the ``off_lane_types``, pedestrians by default, which match none) at the
speed :math:`\lVert\bar{\mathbf{z}}_i\rVert` of the mean step vector above (a variant takes its speed at once,
or with ``anchor_speed_profile = "ramp"`` by one constant acceleration to the same endpoint:
:func:`~ffinet_pyg.baselines.speed_progress`). Mode :math:`k` then starts from a route the map allows: the heads learn where agents leave
their lane and how they change speed, and the score head, which sees every mode's endpoint,
learns which route is taken. The anchors are inputs (no gradient) and add no parameters. A lane
path follows the centre line's polyline, corners included; with B-spline trajectories each is
replaced by its least-squares B-spline (:meth:`~ffinet_pyg.nn.trajectory_basis.TrajectoryBasis.project`,
centimetres off on average), so that every trajectory stays smooth by construction.

With ``kinematic_start`` :math:`T_s > 0` every trajectory leaves the current position at the
agent's current velocity. The anchor is first blended from the rollout of the last observed step
vector into its own path over the first :math:`T_s` steps (:func:`kinematic_start`; before the
B-spline fit, so trajectories stay in the basis' span), and every residual starts at rest (its
first control-point increment fixed at zero, ``rest_start`` of the basis):
:math:`\Delta\hat{\mathbf{p}}^{k,t}_i = O(t^2)`. Without it a lane path starts along its lane at
the last second's mean speed, and an under-trained head adds its own offset at once: measured on
a main job's checkpoint, the top mode was 0.18 m off the truth 0.1 s ahead where constant velocity
is 0.02 m off, and worse than constant velocity up to 1 s ahead; that is what a short future (a
pedestrian seen for another second) is scored on.

With ``score_mode_embedding`` the score head also knows which mode it scores,

.. math::
    s^k_i = \operatorname{MLP}^3([\operatorname{MLP}^4(\hat{\mathbf{p}}^{k,T_p}_i) + \mathbf{m}_k, \mathbf{g}_i]),

a learned :math:`\mathbf{m}_k` per mode (zero at the start). The shared score head of Eq. 13 sees
only a mode's endpoint; with the lane-path anchor each mode has a role (the first the lane-following
path), and :math:`\mathbf{m}_k` lets the scores learn how often each role is the one taken.

With ``score_steps`` :math:`(s_1, \dots)` the score head reads each mode's positions at those steps
beside its endpoint,

.. math::
    s^k_i = \operatorname{MLP}^3([\operatorname{MLP}^4([\hat{\mathbf{p}}^{k,T_p}_i, \hat{\mathbf{p}}^{k,s_1}_i, \dots]), \mathbf{g}_i]),

so that two modes that end alike but get there differently (one braking now, one late; a turn and a
lane change) score apart. They are detached as the endpoint is.

With ``init_offset`` (config ``score_init_offset``) each of those positions comes with its offset from
the initial prediction :math:`\hat{\mathbf{p}}^{c}_i` of future feedback at the same step,

.. math::
    s^k_i = \operatorname{MLP}^3([\operatorname{MLP}^4([\hat{\mathbf{p}}^{k,T_p}_i,
    \hat{\mathbf{p}}^{k,T_p}_i - \hat{\mathbf{p}}^{c,T_p}_i, \dots]), \mathbf{g}_i]),

both detached: the scores can weigh a mode by how far it departs from the one trajectory regressed
on the agent's own motion, and no score gradient reaches either trajectory.

Which mode ranks first is a decoding choice the paper leaves to the argmax of the scores.
:func:`rank_min_risk` instead gives the top score to the mode of least expected endpoint
error under the predicted mixture (a minimum-Bayes-risk choice):

.. math::
    k^\star_i = \arg\min_k \sum_j \pi^j_i \,
    \lVert \hat{\mathbf{p}}^{k,T_p}_i - \hat{\mathbf{p}}^{j,T_p}_i \rVert, \qquad
    \pi_i = \operatorname{softmax}(s_i),

by swapping the scores of :math:`k^\star_i` and of the argmax; every trajectory and the set of
probabilities stay as they are. The most probable mode is the one most often *best*, while the
K = 1 metrics score the error of the one mode shown; :math:`k^\star` minimises that error's
expectation under the model's own mixture.
"""

from __future__ import annotations

from typing import Optional, Tuple, Union

import torch
from torch import Tensor, nn

from ..config import OFF_LANE_TYPES
from ..data.av2_reader import OBJECT_TYPES
from ..nn.mlp import MLP2, MLP3, make_norm
from ..nn.trajectory_basis import TrajectoryBasis


def constant_velocity_anchor(x: Tensor, x_mask: Tensor, num_future_steps: int,
                             window: Union[int, Tensor]) -> Tensor:
    """``[N, T_p, 2]``: the mean of each agent's last ``window`` valid step vectors ``x [N, T-1, 2]``
    (agent frame; ``x_mask [N, T-1]``) times 1..T_p, in float32; zero where none of them is valid.
    ``window``: one for every agent, or one each (``[N]``, :func:`anchor_windows`)."""
    steps = x.size(1)
    if isinstance(window, Tensor):
        back = torch.arange(steps, 0, -1, device=x.device)                   # steps back: T-1 .. 1
        inside = back[None, :] <= window.to(x.device)[:, None]               # [N, T-1]
        xs, m = x.float(), (x_mask & inside).float()
    else:
        xs, m = x[:, -window:].float(), x_mask[:, -window:].float()
    v = (xs * m.unsqueeze(-1)).sum(1) / m.sum(1, keepdim=True).clamp(min=1.0)            # [N, 2]
    t = torch.arange(1, num_future_steps + 1, device=x.device, dtype=torch.float32)
    return t[None, :, None] * v[:, None, :]


def track_age(x_mask: Tensor) -> Tensor:
    """``[N]`` long: history steps since each agent's first observed step vector (``x_mask [N, T-1]``;
    0: none observed). A track of age at most 15 began at most 1.5 s before the current step."""
    steps = x_mask.size(1)
    none = torch.full((x_mask.size(0),), steps, dtype=torch.long, device=x_mask.device)
    first = torch.where(x_mask.any(1), x_mask.float().argmax(1), none)
    return steps - first


def anchor_windows(agent, cfg) -> Tensor:
    r"""``[N]``: the steps averaged into each agent's anchor velocity, :math:`W_i =
    \min(W, \max(1, \mathrm{age}_i - S))`: :math:`W` is ``cfg.pedestrian_anchor_window`` for
    pedestrians (their step vectors swing with their gait), ``cfg.anchor_window`` for the rest;
    :math:`S` = ``cfg.anchor_startup_steps`` keeps the window off a track's first :math:`S` steps
    (:func:`track_age`), where a tracker's start-up transient under-reports the speed, so a young
    track's anchor takes its last step vector (0: no such limit)."""
    n = agent.x.size(0)
    out = torch.full((n,), cfg.anchor_window, dtype=torch.long, device=agent.x.device)
    if "object_type" in agent:
        out[agent.object_type == OBJECT_TYPES.index("pedestrian")] = cfg.pedestrian_anchor_window
    if cfg.anchor_startup_steps > 0:
        out = torch.minimum(out, (track_age(agent.x_mask) - cfg.anchor_startup_steps).clamp(min=1))
    return out


def lane_path_anchor(data, num_future_steps: int, num_modes: int, lane_dilations, window: Union[int, Tensor],
                     off_lane_types=OFF_LANE_TYPES, speed_profile: str = "constant") -> Tensor:
    """``[N, K, T_p, 2]`` (agent frame, float32, no gradient): the ``lane-paths`` heuristic's K
    modes (:class:`~ffinet_pyg.baselines.LanePaths`), walked at each agent's mean step vector of
    its last ``window`` (an int, or ``[N]``) valid steps (:func:`constant_velocity_anchor`'s velocity); agents of the
    ``off_lane_types`` match no lane (constant velocity and its speed variants); ``speed_profile``:
    how the speed variants reach their speed (:func:`~ffinet_pyg.baselines.speed_progress`)."""
    from ..baselines import LanePaths          # baselines import the model's output type

    agent = data["agent"]
    with torch.no_grad(), torch.autocast(agent.x.device.type, enabled=False):
        velocity = constant_velocity_anchor(agent.x, agent.x_mask, 1, window)[:, 0]       # [N, 2]
        modes = LanePaths(num_future_steps, lane_dilations, num_modes, off_lane_types,
                          speed_profile).modes(data, velocity)
    return modes.float()


def kinematic_start(anchor: Tensor, x: Tensor, x_mask: Tensor, steps: int) -> Tensor:
    r"""The anchor ``[N, T_p, 2]`` or ``[N, K, T_p, 2]`` (agent frame) made to leave the current
    position at the agent's current velocity:

    .. math::
        \tilde{\mathbf{a}}^t = \mathbf{a}^t + (1 - s_t)\,(t\,\mathbf{v} - \mathbf{a}^t), \qquad
        s_t = \operatorname{smoothstep}(\min(t / T_s, 1)),

    with :math:`\mathbf{v}` the last observed step vector (``x [N, T-1, 2]``, metres a step) and
    :math:`T_s` = ``steps``: the constant-velocity rollout at first, the anchor's own path from step
    :math:`T_s` on, a :math:`C^1` blend between. A lane path starts along its lane and at the speed
    of the last second, not along the agent's heading at its speed now; the blend removes that
    kink at :math:`t = 0`. Agents whose last step is unobserved keep the anchor as it is."""
    t = torch.arange(1, anchor.size(-2) + 1, device=anchor.device, dtype=torch.float32)
    seen = x_mask[:, -1].float()                                                   # [N]
    v = x[:, -1].float() * seen[:, None]
    cv = t[None, :, None] * v[:, None, :]                                          # [N, T_p, 2]
    r = (t / steps).clamp(max=1.0)
    w = (1.0 - r * r * (3.0 - 2.0 * r))[None, :, None] * seen[:, None, None]       # [N, T_p, 1]
    if anchor.dim() == 4:
        cv, w = cv.unsqueeze(1), w.unsqueeze(1)
    anchor = anchor.float()
    return anchor + w * (cv - anchor)


def rank_min_risk(traj: Tensor, logits: Tensor) -> Tensor:
    r"""Scores ``[N, K]`` with those of the argmax mode and of :math:`k^\star` (least expected
    endpoint distance to the mixture, module docstring) swapped; ``traj [N, K, T_p, 2]``.
    Each agent keeps its own probabilities, so K = 6 metrics other than brier do not change."""
    prob = torch.softmax(logits.float(), -1)
    end = traj[:, :, -1].float()                                             # [N, K, 2]
    risk = (torch.cdist(end, end) * prob.unsqueeze(1)).sum(-1)               # [N, K]: E_j ||p_k - p_j||
    best = risk.argmin(-1, keepdim=True)
    top = logits.argmax(-1, keepdim=True)
    out = logits.scatter(1, best, logits.gather(1, top))
    return out.scatter(1, top, logits.gather(1, best))


class MultiModalPredictor(nn.Module):
    """Returns ``(trajectories [N, K, T_p, 2], score logits [N, K])``."""

    def __init__(self, hidden: int, num_modes: int, num_future_steps: int, norm: str = "layer",
                 endpoint_scale: float = 1.0, input_norm: bool = False, trajectory_points: int = 0,
                 mode_embedding: bool = False, rest_start: bool = False, score_steps=(),
                 init_offset: bool = False) -> None:
        super().__init__()
        self.input_norm = make_norm(norm, hidden) if input_norm else None
        self.num_modes = num_modes
        self.endpoint_scale = float(endpoint_scale)
        self.num_future_steps = num_future_steps
        # rest_start: every mode a residual that leaves the anchor's start velocity as it is (u_1 = 0)
        self.basis = (TrajectoryBasis(num_future_steps, trajectory_points, rest_start=rest_start)
                      if trajectory_points else None)
        outputs = self.basis.num_free if trajectory_points else num_future_steps
        self.branches = nn.ModuleList([MLP3(hidden, hidden, 2 * outputs, norm) for _ in range(num_modes)])
        # the future steps read by the score head: the endpoint first, then ``score_steps`` (1-based)
        self.score_index = [num_future_steps - 1] + [int(k) - 1 for k in score_steps]
        self.init_offset = bool(init_offset)
        self.endpoint = MLP2(2 * len(self.score_index) * (2 if init_offset else 1), hidden)   # MLP^4
        self.score = MLP3(2 * hidden, hidden, 1, norm)
        # m_k: zero at the start, so an untrained head scores as the paper's does
        self.mode_embedding = nn.Parameter(torch.zeros(num_modes, hidden)) if mode_embedding else None

    def forward(self, g: Tensor, anchor: Optional[Tensor] = None,
                init: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """``anchor`` (optional): a rollout every mode is a residual on, ``[N, T_p, 2]``, or one
        per mode, ``[N, K, T_p, 2]``. ``init [N, T_p, 2]``: the initial prediction, read with
        ``init_offset`` (required then) and ignored without."""
        if self.input_norm is not None:
            g = self.input_norm(g)
        raw = torch.stack([b(g) for b in self.branches], 1)
        if self.basis is not None:                            # control-point increments -> B-spline
            traj = self.basis(raw.view(g.size(0), self.num_modes, self.basis.num_free, 2))
        else:                                                 # step vectors -> positions
            traj = raw.view(g.size(0), self.num_modes, self.num_future_steps, 2).float().cumsum(2)
        if anchor is not None:
            traj = traj + (anchor.unsqueeze(1) if anchor.dim() == 3 else anchor)
        points = traj[:, :, self.score_index].detach()                                    # [N, K, P, 2]
        if self.init_offset:
            if init is None:
                raise ValueError("init_offset: the score head needs the initial prediction (init)")
            offset = points - init[:, self.score_index].detach().float().unsqueeze(1)
            points = torch.cat([points, offset], 2)                                       # [N, K, 2P, 2]
        points = points.flatten(2)                                                         # [N, K, 2P | 4P]
        end = self.endpoint((points / self.endpoint_scale).to(g.dtype))                   # [N, K, H]
        if self.mode_embedding is not None:
            end = end + self.mode_embedding.to(end.dtype)                                  # + m_k
        score = self.score(torch.cat([end, g.unsqueeze(1).expand(-1, self.num_modes, -1)], -1)).squeeze(-1)
        return traj, score
