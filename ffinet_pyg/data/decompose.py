r"""Data decomposition (paper Sec. III-B).

A scene's absolute coordinates are split into

* **position vectors** :math:`\mathbf{v}^t_i = \mathbf{p}^t_i - \mathbf{p}^{t-1}_i`
  of every agent, rotated into the agent's own frame (Eq. 1, :math:`\mathbf{z}^t_i`),
  with a padding mask :math:`\mathbf{a}_i`; lane nodes likewise;
* **current positions** :math:`\mathbf{p}^T_i` and lane-node centres
  :math:`\mathbf{p}^{k,c}_\xi`, kept in the *scene frame* (origin at the focal
  agent's current position, x-axis along its heading);
* **headings** :math:`\theta`, from which the graph derives the relative
  relationships :math:`(\Delta\mathbf{p}, \Delta\theta)` of every edge.

Nothing is lost: :func:`restore_agent_history`, :func:`restore_agent_future`
and :func:`restore_lane_points` invert the decomposition back to city
coordinates. The origin and the scene rotation are kept in float64, so city
coordinates of several kilometres come back to well under a millimetre.

Conventions (``docs/design.md``): agent frame origin at :math:`\mathbf{p}^T_i`, x-axis
along :math:`\theta_i`, the direction of the chord :math:`\mathbf{p}^T_i - \mathbf{p}^{T-k}_i` over
the last ``heading_window`` steps (5; the paper's last displacement is ``heading_window=1``)
when the agent moved on average at least ``heading_min_step`` metres a step, else the recorded
heading (:func:`agent_headings`). A lane node's heading is the direction of its own vector, so its vector
in its own frame is ``(length, 0)``. Argoverse 2 lanes have no turn-direction
attribute: it is derived from the total heading change along each lane segment
(left / right beyond ``turn_threshold``, else none).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict

import numpy as np

from ..config import FFINetConfig
from .av2_reader import MapArrays, ScenarioArrays, lane_centerlines
from .errors import SceneError

#: Lane node turn attribute values.
TURN_NONE, TURN_LEFT, TURN_RIGHT = 0, 1, 2


def wrap_angle(a):
    """Wrap angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def rotate(v: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate 2D vectors ``v[..., 2]`` counter-clockwise by ``angle`` (broadcast)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


@dataclass
class DecomposedScene:
    """A scene split into vectors, current positions and headings (numpy)."""

    scenario_id: str
    city: str
    origin: np.ndarray        # [2] float64, city coordinates of the scene origin
    theta: float              # scene rotation (focal heading in the city frame)
    agent: Dict[str, np.ndarray]
    #: lane segments: scene-frame ``points [S, P, 2]`` and the attributes of
    #: :data:`SEGMENT_ATTRS` (:func:`lane_nodes` turns them into lane nodes).
    lane_segment: Dict[str, np.ndarray]
    #: segment-level topology: ``successor`` [E, 2] rows, ``left_neighbor`` and
    #: ``right_neighbor`` [S] (-1 where none), all as lane-segment indices.
    lane_topology: Dict[str, np.ndarray]

    @property
    def lane(self) -> Dict[str, np.ndarray]:
        """Lane nodes (:func:`lane_nodes`)."""
        return lane_nodes(self.lane_segment)


def agent_headings(position: np.ndarray, valid: np.ndarray, recorded: np.ndarray,
                   t: int, min_step: float, window: int = 1) -> np.ndarray:
    r"""Heading at step ``t``: the direction of the chord :math:`\mathbf{p}^t - \mathbf{p}^{t-k}`,
    ``k`` the farthest step back within ``window`` at which the agent was observed, where that
    chord is at least ``min_step * k`` metres long (on average ``min_step`` a step); else the
    recorded heading. ``window=1`` is the paper's last displacement. A longer window keeps a
    parked object's frame off its tracker jitter: on the three shared real Argoverse 2 scenes, 2 of
    27 agents that stand still get a frame more than 30 degrees off their recorded heading with one
    step and none with 2 to 10, while a moving agent's heading moves little from its direction of
    travel (90th percentile 4.3 degrees with one step, 5.4 with five;
    ``benchmarks/agent_frames.py``)."""
    n = position.shape[0]
    k = np.zeros(n, dtype=np.int64)
    for back in range(1, max(1, window) + 1):          # a handful of steps, vectorised over agents
        if t - back < 0:
            break
        k = np.where(valid[:, t - back], back, k)
    has = k > 0
    prev = position[np.arange(n), t - np.maximum(k, 1)]
    disp = position[:, t] - prev
    moved = has & (np.hypot(disp[:, 0], disp[:, 1]) >= min_step * np.maximum(k, 1))
    return np.where(moved, np.arctan2(disp[:, 1], disp[:, 0]), recorded[:, t])


def decompose_agents(scen: ScenarioArrays, cfg: FFINetConfig):
    """Agents observed at the current step, decomposed. Returns (origin, theta, dict)."""
    T, Tp = cfg.num_hist_steps, cfg.num_future_steps
    if scen.num_steps < T:
        raise SceneError(scen.path, f"has {scen.num_steps} steps, fewer than the {T} observed steps")
    cur = T - 1
    keep = scen.valid[:, cur]
    if not keep.any():
        raise SceneError(scen.path, f"no agent is observed at the current step {cur}")
    focal = np.flatnonzero(scen.track_id == scen.focal_track_id)
    if len(focal) != 1 or not keep[focal[0]]:
        raise SceneError(scen.path, f"focal track {scen.focal_track_id!r} is not observed at the current step {cur}")

    pos = scen.position[keep]
    valid = scen.valid[keep]
    steps = pos.shape[1]
    if steps < T + Tp:  # test split: no future, or a short scenario
        pos = np.concatenate([pos, np.zeros((len(pos), T + Tp - steps, 2))], 1)
        valid = np.concatenate([valid, np.zeros((len(valid), T + Tp - steps), bool)], 1)
    pos, valid = pos[:, :T + Tp], valid[:, :T + Tp]
    theta = agent_headings(pos, valid, scen.heading[keep], cur, cfg.heading_min_step, cfg.heading_window)
    p_cur = pos[:, cur]

    f = int(np.flatnonzero(np.flatnonzero(keep) == focal[0])[0])
    origin, theta_s = p_cur[f].copy(), float(theta[f])

    # z^t_i = R_i^T v^t_i, t = 1..T-1 (agent frame); a_i marks valid vectors.
    hist_mask = valid[:, 1:T] & valid[:, :T - 1]
    z = rotate(pos[:, 1:T] - pos[:, :T - 1], -theta[:, None])
    z[~hist_mask] = 0.0
    # future targets relative to p^T_i, in the agent frame.
    fut_mask = valid[:, T:T + Tp]
    y = rotate(pos[:, T:T + Tp] - p_cur[:, None], -theta[:, None])
    y[~fut_mask] = 0.0

    loss_mask = (valid.sum(1) > cfg.loss_min_valid_steps) & fut_mask.any(1)
    agent = dict(
        pos=rotate(p_cur - origin, -theta_s),
        heading=wrap_angle(theta - theta_s),
        x=z, x_mask=hist_mask, y=y, y_mask=fut_mask, loss_mask=loss_mask,
        object_type=scen.object_type[keep], category=scen.category[keep],
        track_id=scen.track_id[keep],
    )
    return origin, theta_s, agent


SEGMENT_ATTRS = ("lane_type", "is_intersection", "left_mark", "right_mark", "turn", "segment_id")


def decompose_lanes(lanes: MapArrays, origin: np.ndarray, theta_s: float, cfg: FFINetConfig):
    """Lane segments in the scene frame: ``points [S, P, 2]`` (float32, what the cache keeps)
    and the per-segment attributes of :data:`SEGMENT_ATTRS`; :func:`lane_nodes` makes the
    LaneGCN-style chains of lane nodes from them."""
    c = lane_centerlines(lanes, cfg.lane_points)                  # [S, P, 2] city
    v = c[:, 1:] - c[:, :-1]                                       # [S, P-1, 2]
    heading = np.arctan2(v[..., 1], v[..., 0])
    total_turn = wrap_angle(heading[:, -1] - heading[:, 0])
    turn = np.where(total_turn > cfg.turn_threshold, TURN_LEFT,
                    np.where(total_turn < -cfg.turn_threshold, TURN_RIGHT, TURN_NONE))
    points = rotate(c - origin, -theta_s).astype(np.float32)
    return dict(points=points, lane_type=lanes.lane_type, is_intersection=lanes.is_intersection,
                left_mark=lanes.left_mark, right_mark=lanes.right_mark, turn=turn, segment_id=lanes.lane_id)


def lane_nodes(segments: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
    """Lane nodes from lane segments (:func:`decompose_lanes`): node ``s * n + k`` is the vector
    from point ``k`` to point ``k + 1`` of segment ``s``, with its centre ``pos``, ``heading`` (the
    vector's direction) and ``x`` (the vector in its own frame, ``(length, 0)``); attributes are
    repeated per node. The graph and the scene cache both go through this one function."""
    c = np.asarray(segments["points"], np.float32)
    v = c[:, 1:] - c[:, :-1]
    n = v.shape[1]
    length = np.hypot(v[..., 0], v[..., 1]).reshape(-1)
    nodes = dict(pos=(0.5 * (c[:, 1:] + c[:, :-1])).reshape(-1, 2),
                 heading=np.arctan2(v[..., 1], v[..., 0]).reshape(-1),
                 x=np.stack([length, np.zeros_like(length)], -1))
    nodes.update({key: np.repeat(np.asarray(segments[key]), n) for key in SEGMENT_ATTRS})
    return nodes


def decompose(scen: ScenarioArrays, lanes: MapArrays, cfg: FFINetConfig) -> DecomposedScene:
    """Decompose a scenario and its map (paper III-B)."""
    origin, theta_s, agent = decompose_agents(scen, cfg)
    segments = decompose_lanes(lanes, origin, theta_s, cfg)
    topology = dict(successor=lanes.successor, left_neighbor=lanes.left_neighbor,
                    right_neighbor=lanes.right_neighbor)
    return DecomposedScene(scen.scenario_id, scen.city, origin, theta_s, agent, segments, topology)



# ----------------------------------------------------------------- restoring
def scene_to_city(p: np.ndarray, origin: np.ndarray, theta: float) -> np.ndarray:
    """Scene-frame points to city coordinates."""
    return rotate(np.asarray(p, np.float64), theta) + origin


def agent_to_city(p: np.ndarray, pos: np.ndarray, heading: np.ndarray,
                  origin: np.ndarray, theta: float) -> np.ndarray:
    """Points ``p[N, ..., 2]`` in each agent's frame to city coordinates."""
    extra = (slice(None),) + (None,) * (p.ndim - 2)
    h = np.asarray(heading, np.float64)[extra]
    scene = rotate(np.asarray(p, np.float64), h) + np.asarray(pos, np.float64)[extra]
    return scene_to_city(scene, origin, theta)


def restore_agent_history(x, x_mask, pos, heading, origin, theta):
    """Observed positions ``[N, T, 2]`` (city) and their mask from the vectors.

    ``p^t = p^T - sum_{s > t} v^s``: a step is restored when every vector
    between it and the current step is valid.
    """
    x = np.asarray(x, np.float64)
    x_mask = np.asarray(x_mask, bool)
    back = np.cumsum(x[:, ::-1], axis=1)[:, ::-1]        # sum_{s >= t} v^s, t = 1..T-1
    offset = np.concatenate([-back, np.zeros_like(x[:, :1])], 1)   # [N, T, 2]
    chain = np.cumprod(x_mask[:, ::-1], axis=1)[:, ::-1].astype(bool)
    mask = np.concatenate([chain, np.ones_like(x_mask[:, :1])], 1)
    return agent_to_city(offset, pos, heading, origin, theta), mask


def restore_agent_future(y, pos, heading, origin, theta):
    """Future positions ``[N, T_p, 2]`` in city coordinates."""
    return agent_to_city(y, pos, heading, origin, theta)


def restore_lane_points(x, pos, heading, origin, theta):
    """Both end points of every lane node, ``[L, 2, 2]`` city."""
    half = 0.5 * np.asarray(x, np.float64)
    ends = np.stack([-half, half], 1)
    return agent_to_city(ends, pos, heading, origin, theta)
