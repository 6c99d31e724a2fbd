"""One typed configuration for data, graph, model and training.

Every field has the paper's value (Sec. IV-A) or, where the paper is silent, the value fixed in
``docs/design.md`` -- **except the fields of** :data:`PAPER_FAITHFUL`, whose defaults depart from
the paper on purpose (each departure, and what it was measured to change, is listed in
``docs/design.md``, "Departures from the paper"); ``FFINetConfig.paper_faithful()`` and the
``--paper-faithful`` flag give the paper's reading of all of them. The fields in
:data:`SCENE_FIELDS` change what preprocessing writes, so they key the cache.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Optional, Tuple, Union


class ConfigError(ValueError):
    """A config value, file or field that cannot be used; the message names it."""


@functools.lru_cache(maxsize=None)
def _field_hints(cls: type) -> Tuple[Tuple[str, Any], ...]:
    """A dataclass's resolved field annotations (resolving them costs 0.3 ms, and a config is made
    for every scene a loader reads)."""
    import typing

    return tuple(typing.get_type_hints(cls).items())


def _check_field(name: str, hint: Any, value: Any) -> Any:
    """``value`` as field ``name`` of type ``hint`` (int, float, bool, str, Optional[int],
    Tuple[int, ...], Tuple[str, ...]) expects it, or :class:`ConfigError`. Bools are not numbers here, ints are floats."""
    def bad(what: str) -> ConfigError:
        return ConfigError(f"config field {name!r} must be {what}, got {value!r} ({type(value).__name__})")
    if hint is bool:
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if hint is int or hint == Optional[int]:
        if value is None and hint != int:
            return None
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("an integer" + (" or null" if hint != int else ""))
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("a number")
        if not math.isfinite(value):
            raise bad("a finite number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise bad("a string")
        return value
    if getattr(hint, "__origin__", None) is tuple:
        if getattr(hint, "__args__", (int,))[0] is str:
            if not isinstance(value, (list, tuple)) or any(not isinstance(v, str) for v in value):
                raise bad("a list of strings")
            return tuple(value)
        if not isinstance(value, (list, tuple)) or any(isinstance(v, bool) or not isinstance(v, int) for v in value):
            raise bad("a list of integers")
        return tuple(value)
    return value


#: how a lane path's speed variants reach their speed (``baselines.speed_progress``): ``constant``, at
#: once (the lane-paths baseline's); ``ramp``, by a constant acceleration from the current speed to
#: the same endpoint
SPEED_PROFILES = ("constant", "ramp")
#: object types that match no lane by default (``FFINetConfig.off_lane_types``; the lane baselines'
#: and the lane-path anchor's default too)
OFF_LANE_TYPES: Tuple[str, ...] = ("pedestrian",)


@dataclass
class FFINetConfig:
    # --- time (Argoverse 2: T = 50 observed, T_p = 60 future steps at 10 Hz)
    num_hist_steps: int = 50
    num_future_steps: int = 60

    # --- scene decomposition (paper III-B)
    #: points per lane-segment centerline (av2's own default); each segment
    #: gives ``lane_points - 1`` lane nodes.
    lane_points: int = 10
    #: an agent's heading comes from its displacement over the last ``heading_window`` steps
    #: when that is at least this long (m) on average a step, otherwise from the recorded heading.
    heading_min_step: float = 0.05
    #: steps of that displacement (paper: 1, the last displacement, which tracker jitter of parked
    #: objects passes about one step in three; ``data.decompose.agent_headings``).
    heading_window: int = 5
    #: an agent counts in the loss when more than this many of its
    #: ``T + T_p`` steps are valid; None = 80 % (the paper's 40 of 50 on AV1).
    min_valid_steps: Optional[int] = None
    #: total heading change (rad) over a lane segment that makes it a turn.
    turn_threshold: float = 0.5235987755982988  # pi / 6
    #: left / right lane-node edges as LaneGCN builds them: the nearest node of the
    #: neighbour segment *or its predecessors and successors*, kept only within
    #: ``lane_neighbor_max_dist`` m and with headings less than ``lane_neighbor_max_angle``
    #: apart (LaneGCN's rule, so also the paper's). False: the nearest node of the
    #: neighbour segment, with no cap (av2's neighbour lists include oncoming lanes).
    lane_neighbor_filter: bool = True
    lane_neighbor_max_dist: float = 6.0
    lane_neighbor_max_angle: float = 0.7853981633974483  # pi / 4

    # --- graph (docs/design.md, paper IV-A: 7 / 6 / 100 m)
    radius_a2l: float = 7.0
    radius_l2a: float = 6.0
    radius_a2a: float = 100.0
    lane_dilations: Tuple[int, ...] = (1, 2, 4, 8, 16, 32)

    # --- model (paper III-C to III-E)
    hidden: int = 128
    num_modes: int = 6
    #: "layer" (= LaneGCN's GroupNorm(1, C) on [N, C]), "group" or "batch".
    norm: str = "layer"
    #: LaneGCN layers of the lane vector encoder and of the L2L interaction
    #: (the paper gives no depths; 1 and 4 reproduce its Table X counts).
    lane_encoder_layers: int = 1
    l2l_layers: int = 4
    #: channels of the trajectory and future encoders' 1D CNN pyramid levels (LaneGCN's
    #: ActorNet: 32, 64, 128, i.e. hidden/4, hidden/2, hidden at the paper's hidden 128). They do
    #: not follow ``hidden`` by themselves: a narrower model sets them (the main job's CPU preset,
    #: hidden 32, uses 16, 32, 32).
    actor_channels: Tuple[int, ...] = (32, 64, 128)

    # --- what the model sees (issue 8). The paper feeds raw metres everywhere; each
    # field below has a "paper" value (see PAPER_FAITHFUL) one flag away.
    #: current positions p^T_i and lane centres p^{k,c}_xi are divided by this length (m)
    #: before the current position encoders MLP^1 (paper: 1, raw metres, which a Norm right
    #: after Linear(2, h) turns into a bearing code).
    position_scale: float = 50.0
    #: Delta p of every relative interaction (and L2L edge) is divided by this length (m)
    #: before MLP^2 (paper: 1).
    rel_pos_scale: float = 10.0
    #: the mode endpoints entering the score head's MLP^4 are divided by this length (m)
    #: (paper: 1).
    endpoint_scale: float = 10.0
    #: every relative interaction block keeps its target's input: o_i = e_i + I(...)
    #: (paper: False; without it a summed neighbourhood drowns the agent's own feature).
    interaction_residual: bool = True
    #: a LayerNorm on g_i at the predictor's input. A residual stream's scale grows with depth
    #: (g's variance reaches ~15 at initialisation), which would drown the endpoint half of
    #: the score head's input [MLP^4(endpoint), g_i] (paper: False).
    predictor_input_norm: bool = False
    #: a learned vector per mode index joins the endpoint half of the score input,
    #: [MLP^4(p^{k,T}) + m_k, g_i] (paper: False, the score head is shared by the modes and does
    #: not know which it scores). With ``trajectory_anchor = "lane_paths"`` mode k has a role
    #: (mode 1 the lane-following path, the rest other routes, then speed variants), and m_k
    #: lets the scores learn how often each role is taken.
    score_mode_embedding: bool = False
    #: future steps (1-based, before the last) whose positions join each mode's endpoint at the
    #: score head's input, MLP^4([p^{k,T_p}, p^{k,s_1}, ...] / endpoint_scale) (paper: (), the
    #: endpoint only). The endpoint alone does not tell a mode that brakes now from one that
    #: brakes late, nor a turn from a lane change that ends at the same point.
    score_steps: Tuple[int, ...] = ()
    #: the score head also reads each mode's offset from the initial prediction at the same steps,
    #: MLP^4([p^{k,T_p}, p^{k,T_p} - p^{c,T_p}, ...] / endpoint_scale) (paper: no, the endpoint
    #: only). The initial prediction is one trajectory regressed on every agent; the offset lets the
    #: scores weigh a mode by how far it departs from it (3 seeds: holdout minFDE(1) 6.02 against
    #: 6.43 m, ``docs/measurements.md``, twenty-third session). Only where there is an initial
    #: prediction: with future feedback off (Table V's baseline) the head reads the modes alone.
    score_init_offset: bool = True
    #: L2L (and the lane encoder's LaneGCN) get the relative terms (Delta p, Delta theta)
    #: of every lane edge, as Eq. 10 writes phi(o_xi, o_zeta, Delta p, theta) (paper's
    #: reference LaneGCN: False).
    lane_relative: bool = True
    #: an embedding of the agent's object type (av2's 10 types) is added to e^v_i
    #: (paper: False).
    use_object_type: bool = True
    #: predicted trajectories (the final K modes and the initial prediction) are cubic B-splines
    #: of this many control points after the current position (``nn/trajectory_basis.py``), smooth
    #: by construction; 0: one step vector a future step (paper), which a head is free to zig-zag.
    trajectory_points: int = 10
    #: what every trajectory (the K modes and the initial prediction) is predicted *around*:
    #: "lane_paths" (mode k is a residual on the k-th path of the lane-paths heuristic, walked at
    #: the agent's speed over its last ``anchor_window`` observed steps, the initial prediction
    #: one on its first; at most 6 modes; needs lane dilation 1; ``modules/predictor.py``),
    #: "constant_velocity" (a residual on the agent's mean step vector of those steps, rolled out
    #: over the horizon) or "none" (paper: the heads give the whole displacement). With an anchor
    #: an agent the model knows little about (a short track, a type it rarely saw) starts from
    #: its own kinematics, and with the lane paths from the routes its map allows.
    trajectory_anchor: str = "lane_paths"
    #: observed step vectors (0.1 s each) averaged into the anchor's velocity: 1, the last one, as
    #: constant velocity uses (10, the last second's mean, lags every agent that brakes or
    #: accelerates: the lane-path heuristic walked at it is 0.4 m worse at K = 6 on simulated
    #: holdout scenes, 8.8 m for Austin's braking focal car; ``docs/measurements.md``)
    anchor_window: int = 1
    #: the same for pedestrians: 10, the last second's mean (a pedestrian's step vectors swing with
    #: its gait: walked at its last step, the lane-path heuristic is 0.3 m worse at K = 6 on
    #: simulated holdout pedestrians, and constant velocity 0.6 m)
    pedestrian_anchor_window: int = 10
    #: the window leaves out a track's first this many steps, W_i = min(window, max(1, age_i - S)):
    #: a tracker starts a track at about half its speed and settles within 1.5 s, so the mean over
    #: a young track's steps lags it (a pedestrian starting to walk most of all; on simulated
    #: validation pedestrians at most 1.5 s old, constant velocity at the last step is 1.07 m off
    #: where the last second's mean is 1.23). 0: no limit (``docs/measurements.md``)
    anchor_startup_steps: int = 15
    #: object types that match no lane, in the lane baselines and the lane-path anchor: their
    #: anchors are constant velocity and its speed variants. Pedestrians walk beside roads and
    #: across bike lanes without following a centre line; on real maps 5 of 10 matched a lane
    #: (and got turning vehicle routes as anchors), in the simulator 2-6 % (``docs/measurements.md``)
    off_lane_types: Tuple[str, ...] = OFF_LANE_TYPES
    #: how the anchor's speed variants (its modes at 0.8x, 1.2x, ... the speed) reach their speed:
    #: "constant" (the lane-paths baseline's: from the first step, which the kinematic start then
    #: blends over its first second, a 12 m/s^2 braking at 10 m/s for the 0.4x variant) or "ramp"
    #: (a constant acceleration from the current speed to the same endpoint; slower than half speed:
    #: a braking to a stop): ``baselines.speed_progress``
    anchor_speed_profile: str = "constant"
    #: every trajectory leaves the current position at the agent's current velocity: the anchor
    #: blends from the rollout of the last observed step vector into its own path over this many
    #: future steps (a smoothstep weight; ``modules/predictor.py``, :func:`kinematic_start`), and with
    #: B-spline trajectories every residual on it starts at rest (u_1 = 0,
    #: ``nn/trajectory_basis.py``). 0: off (paper: no anchor at all). Without an anchor
    #: (``trajectory_anchor = "none"``) there is nothing to blend and it does nothing
    #: (:attr:`kinematic_steps`).
    kinematic_start: int = 10

    # --- ablation switches (Tables V-VIII); a part switched off has no parameters
    #: current fusion: "nearest" (paper), "neighbors" or "none" (Table VII).
    current_fusion: str = "nearest"
    #: encode current positions at all (Table VI "w/o current position").
    use_current_positions: bool = True
    #: relative information in every interaction block (Table VI "w/o relatives").
    use_relative: bool = True
    #: future feedback module parts (Table VIII); all three off = no module (Table V).
    use_feedback: bool = True
    use_future_interaction: bool = True
    use_feedforward: bool = True
    use_global_fusion: bool = True

    # --- loss (paper IV-A): L = L_reg + lambda L_end + beta L_cls + gamma L^c_reg
    endpoint_weight: float = 0.5       # lambda
    cls_weight: float = 2.0            # beta
    #: gamma: the text says 0.5, Table XI shows the reported model used 0.2.
    init_weight: float = 0.2
    #: m: where every regression term's smooth-L1 turns from quadratic to linear (paper and
    #: PyTorch: 1). Under it an error's gradient shrinks with the error, so a future step a few
    #: centimetres off (the first second, a pedestrian) barely trains
    reg_beta: float = 1.0
    #: LaneGCN's max-margin classification: margin, and which pairs count
    #: (best mode within cls_threshold m of the truth, others cls_ignore m worse).
    cls_margin: float = 0.2
    cls_threshold: float = 2.0
    cls_ignore: float = 0.2
    #: "max_margin" (paper, LaneGCN: hinge pairs pooled over the batch, only agents whose
    #: best mode ends within cls_threshold), "cross_entropy" (every loss agent counts
    #: once: softmax cross-entropy of the scores against its best mode) or
    #: "soft_cross_entropy" (against softmax(-FDE_k / cls_temperature) over the modes).
    cls_loss: str = "cross_entropy"
    cls_temperature: float = 2.0
    #: weight of a joint winner-takes-all regression term: each scene's loss agents are
    #: regressed in the one mode index k* of lowest mean endpoint error, so that mode k of
    #: every agent forms a consistent world k (paper: 0, per-agent WTA only).
    joint_weight: float = 0.0
    #: which mode ranks first at inference (the scores are untouched in training):
    #: "probability" (paper: the argmax of the scores) or "min_risk" (the mode of least
    #: expected endpoint error under the predicted mixture takes the top score, by a swap;
    #: ``modules/predictor.py``). A decoding choice: evaluate / predict / visualize take
    #: ``--mode-ranking`` for any checkpoint.
    mode_ranking: str = "min_risk"

    # --- training (paper IV-A, LaneGCN's schedule)
    epochs: int = 40
    batch_size: int = 64
    lr: float = 1e-3
    lr_decayed: float = 1e-4
    lr_decay_epoch: int = 32
    #: a short run's optimiser steps: under a time budget where ``train --min-epochs`` has to shrink
    #: the epochs (fewer whole epochs fit than it owes: a slow CPU), every loaded batch is trained as
    #: optimiser steps of at most this many scenes, so that the few epochs that fit take more steps.
    #: The epochs, their scenes and the loader stay the same. 0: off (paper: one step a batch).
    short_run_batch_size: int = 0
    #: "step" (paper, LaneGCN's): ``lr`` until ``lr_decay_epoch``, then ``lr_decayed``;
    #: "geometric": from ``lr`` down to ``lr_decayed`` by the same factor every epoch, the last
    #: planned epoch at ``lr_decayed``; "cosine": half a cosine from ``lr`` down to ``lr_decayed``
    #: at the last planned epoch. Under a time budget the plan of both is the epochs that fit,
    #: judged again before every epoch (``train.geometric_lr``, ``train.cosine_lr``).
    lr_schedule: str = "step"
    #: exponential moving average of the weights (Polyak averaging), per optimiser step:
    #: :math:`\bar\theta \leftarrow \beta_n \bar\theta + (1 - \beta_n)\,\theta` with
    #: :math:`\beta_n = \min(\beta, (1 + n) / (10 + n))` after step :math:`n`, so that a short run
    #: averages its last tenth or so of steps and a long one the last :math:`1 / (1 - \beta)`. The
    #: average is what is validated, selected and written as a checkpoint's ``model``; training
    #: goes on from the raw weights (``train_model`` in ``last.pt``). 0: off (paper: no average).
    ema_decay: float = 0.0
    #: dropout on the agent features between the model's stages (training only): after the
    #: encoders and current fusion (:math:`\mathbf{e}_i`), after the observation interaction
    #: (:math:`\mathbf{o}_i`) and before the predictor (:math:`\mathbf{g}_i`). 0: off (paper: none; 0.1 was
    #: measured and not kept: the first-ranked mode got worse, docs/measurements.md).
    dropout: float = 0.0
    #: young-track augmentation (training only, ``ffinet_pyg/augment.py``): each training agent
    #: other than the focal one, with this probability, keeps only its last L history step vectors,
    #: L uniform in 1 .. ``young_track_steps``, as if its track had begun then (an agent whose anchor
    #: window is longer than one step only if it is of the ``off_lane_types``, whose anchors are
    #: remade). 0: off (paper: no augmentation).
    young_track_rate: float = 0.2
    young_track_steps: int = 15
    #: a tracker's error added to training histories (training only, ``ffinet_pyg/augment.py``,
    #: :func:`~ffinet_pyg.augment.jitter_histories`): each training agent, with probability
    #: ``history_noise_rate``, gets positions off by the simulator's kind of tracker error (AR(1) of
    #: step correlation ``history_noise_correlation`` averaged over ``history_noise_smoothing`` steps)
    #: of marginal standard deviation u * ``history_noise`` metres, u uniform in [0, 1], times
    #: ``history_noise_pedestrian`` for pedestrians; its current position and future stay.
    #: 0: off (paper: no augmentation; 0.3 was measured and not kept: docs/measurements.md).
    history_noise: float = 0.0
    history_noise_rate: float = 0.5
    history_noise_pedestrian: float = 0.3
    history_noise_correlation: float = 0.87
    history_noise_smoothing: int = 9
    seed: int = 0

    def __post_init__(self) -> None:
        for f, hint in _field_hints(type(self)):
            setattr(self, f, _check_field(f, hint, getattr(self, f)))

        def need(ok: bool, message: str) -> None:
            if not ok:
                raise ConfigError(message)
        need(self.num_hist_steps >= 2 and self.num_future_steps >= 1,
             f"num_hist_steps must be >= 2 and num_future_steps >= 1, got {self.num_hist_steps} and {self.num_future_steps}")
        need(self.lane_points >= 2, f"lane_points must be >= 2, got {self.lane_points}")
        need(self.lr_schedule in ("step", "geometric", "cosine"),
             f"lr_schedule must be 'step', 'geometric' or 'cosine', got {self.lr_schedule!r}")
        need(0.0 <= self.ema_decay < 1.0, f"ema_decay must be in [0, 1) (0: off), got {self.ema_decay}")
        need(0.0 <= self.young_track_rate <= 1.0,
             f"young_track_rate must be in [0, 1] (0: off), got {self.young_track_rate}")
        need(1 <= self.young_track_steps < self.num_hist_steps,
             f"young_track_steps must be in 1 .. {self.num_hist_steps - 1} (history step vectors kept), "
             f"got {self.young_track_steps}")
        need(0.0 <= self.dropout < 1.0, f"dropout must be in [0, 1) (0: off), got {self.dropout}")
        need(self.history_noise >= 0.0, f"history_noise must be >= 0 (metres; 0: off), got {self.history_noise}")
        need(0.0 <= self.history_noise_rate <= 1.0,
             f"history_noise_rate must be in [0, 1], got {self.history_noise_rate}")
        need(self.history_noise_pedestrian >= 0.0,
             f"history_noise_pedestrian must be >= 0 (a factor on history_noise), got {self.history_noise_pedestrian}")
        need(0.0 <= self.history_noise_correlation < 1.0,
             f"history_noise_correlation must be in [0, 1) (AR(1) coefficient a step), got {self.history_noise_correlation}")
        need(self.history_noise_smoothing >= 1,
             f"history_noise_smoothing must be >= 1 (steps averaged), got {self.history_noise_smoothing}")
        need(self.trajectory_points == 0 or self.trajectory_points >= 3,
             f"trajectory_points must be 0 (step vectors) or at least 3, got {self.trajectory_points}")
        need(self.anchor_speed_profile in SPEED_PROFILES,
             f"anchor_speed_profile must be one of {SPEED_PROFILES}, got {self.anchor_speed_profile!r}")
        need(self.trajectory_anchor in TRAJECTORY_ANCHORS,
             f"trajectory_anchor must be one of {TRAJECTORY_ANCHORS}, got {self.trajectory_anchor!r}")
        need(self.anchor_startup_steps >= 0,
             f"anchor_startup_steps must be >= 0 (history steps; 0: no limit), got {self.anchor_startup_steps}")
        need(self.kinematic_start >= 0, f"kinematic_start must be >= 0 (future steps; 0: off), got {self.kinematic_start}")
        if self.trajectory_anchor == "lane_paths":
            need(self.num_modes <= 6, f"trajectory_anchor 'lane_paths' gives at most 6 modes, got num_modes "
                 f"{self.num_modes} (for more modes set trajectory_anchor to 'none' or 'constant_velocity')")
            need(1 in self.lane_dilations,
                 f"trajectory_anchor 'lane_paths' walks successor edges: lane_dilations must include 1, "
                 f"got {list(self.lane_dilations)} (or set trajectory_anchor to 'none' or 'constant_velocity')")
        from .data.av2_reader import OBJECT_TYPES

        unknown = [t for t in self.off_lane_types if t not in OBJECT_TYPES]
        need(not unknown, f"off_lane_types must be av2 object types ({', '.join(OBJECT_TYPES)}), got {unknown}")
        for name in ("hidden", "num_modes", "epochs", "batch_size", "heading_window", "anchor_window",
                     "pedestrian_anchor_window"):
            need(getattr(self, name) >= 1, f"{name} must be at least 1, got {getattr(self, name)}")
        for name in ("lane_encoder_layers", "l2l_layers", "lr_decay_epoch", "short_run_batch_size"):
            need(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        need(self.min_valid_steps is None or self.min_valid_steps >= 0,
             f"min_valid_steps must be >= 0 or null, got {self.min_valid_steps}")
        need(self.current_fusion in ("nearest", "neighbors", "none"),
             f"current_fusion must be nearest, neighbors or none, got {self.current_fusion!r}")
        need(self.norm in ("layer", "group", "batch"), f"norm must be layer, group or batch, got {self.norm!r}")
        need(self.mode_ranking in MODE_RANKINGS,
             f"mode_ranking must be one of {MODE_RANKINGS}, got {self.mode_ranking!r}")
        need(all(1 <= k < self.num_future_steps for k in self.score_steps)
             and len(set(self.score_steps)) == len(self.score_steps),
             f"score_steps must be distinct future steps in 1..{self.num_future_steps - 1}, got "
             f"{list(self.score_steps)}")
        need(self.cls_loss in CLS_LOSSES, f"cls_loss must be one of {CLS_LOSSES}, got {self.cls_loss!r}")
        for name in ("position_scale", "rel_pos_scale", "endpoint_scale", "lane_neighbor_max_dist",
                     "cls_temperature", "reg_beta", "radius_a2l", "radius_l2a", "radius_a2a", "lr"):
            need(getattr(self, name) > 0, f"{name} must be a positive number, got {getattr(self, name)!r}")
        for name in ("joint_weight", "endpoint_weight", "cls_weight", "init_weight", "cls_margin", "cls_threshold",
                     "cls_ignore", "lr_decayed", "heading_min_step", "turn_threshold", "lane_neighbor_max_angle"):
            need(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)!r}")
        need(len(self.actor_channels) > 0 and all(c >= 1 for c in self.actor_channels),
             f"actor_channels must be one or more positive integers, got {list(self.actor_channels)}")
        need(len(self.lane_dilations) > 0 and all(d >= 1 for d in self.lane_dilations)
             and len(set(self.lane_dilations)) == len(self.lane_dilations),
             f"lane_dilations must be distinct positive integers, got {list(self.lane_dilations)}")

    # ------------------------------------------------------------------ utils
    @property
    def use_future_feedback(self) -> bool:
        """The future feedback module exists when any of its interactions is on."""
        return self.use_feedback or self.use_future_interaction or self.use_feedforward

    @property
    def score_reads_init(self) -> bool:
        """The score head reads each mode's offset from the initial prediction (``score_init_offset``
        where future feedback makes one)."""
        return self.score_init_offset and self.use_future_feedback

    @property
    def kinematic_steps(self) -> int:
        """The blend the model applies: ``kinematic_start`` where trajectories have an anchor, else 0."""
        return self.kinematic_start if self.trajectory_anchor != "none" else 0

    @property
    def control_points(self) -> int:
        """The B-spline control points the model uses: ``trajectory_points``, at most one a future
        step (a horizon shorter than 3 steps takes step vectors); 0 for step vectors."""
        if self.trajectory_points == 0 or self.num_future_steps < 3:
            return 0
        return min(self.trajectory_points, self.num_future_steps)

    @property
    def num_lane_relations(self) -> int:
        return 2 * len(self.lane_dilations) + 2

    @property
    def loss_min_valid_steps(self) -> int:
        if self.min_valid_steps is not None:
            return self.min_valid_steps
        return int(0.8 * (self.num_hist_steps + self.num_future_steps))

    def to_dict(self) -> Dict[str, Any]:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def paper_faithful(cls, **overrides: Any) -> "FFINetConfig":
        """The paper's reading of every field that this package changes by default."""
        return cls(**{**PAPER_FAITHFUL, **overrides})

    @classmethod
    def from_dict(cls, d: Dict[str, Any], legacy: bool = False) -> "FFINetConfig":
        """A config from its dict. ``legacy=True`` (checkpoints): a field the dict lacks
        because it was written before that field existed takes the value that reproduces the
        model it was saved with (:data:`LEGACY_VALUES`), not today's default."""
        if not isinstance(d, dict):
            raise ConfigError(f"a config is a JSON object of fields, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"unknown config keys {unknown}")
        if legacy and "anchor_window" in d and "pedestrian_anchor_window" not in d:
            d = {**d, "pedestrian_anchor_window": d["anchor_window"]}     # one window for all, then
        if legacy:
            d = {**{k: v for k, v in LEGACY_VALUES.items() if k not in d}, **d}
        return cls(**d)

    @classmethod
    def load(cls, path: Union[str, Path]) -> "FFINetConfig":
        """A config from a JSON file; :class:`ConfigError` naming the file and the problem."""
        try:
            text = Path(path).read_text()
        except FileNotFoundError:
            raise ConfigError(f"{path}: config file not found") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{path}: config file not readable ({exc})") from None
        try:
            return cls.from_dict(json.loads(text))
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}: not a JSON config ({exc})") from None
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"{path}: not a valid FFINet config ({exc})") from None

    def save(self, path: Union[str, Path]) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    def scene_key(self) -> str:
        """A short hash of the fields that change preprocessed scenes and of the cache format
        (:data:`CACHE_FORMAT`): a cache written another way lives in another folder."""
        d = self.to_dict()
        blob = json.dumps({**{k: d[k] for k in SCENE_FIELDS}, "cache_format": CACHE_FORMAT}, sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:10]


#: Fields that change what preprocessing writes (and so key the cache).
SCENE_FIELDS: Tuple[str, ...] = (
    "num_hist_steps", "num_future_steps", "lane_points", "heading_min_step", "heading_window",
    "min_valid_steps", "turn_threshold", "radius_a2l", "radius_l2a",
    "radius_a2a", "lane_dilations", "lane_neighbor_filter", "lane_neighbor_max_dist",
    "lane_neighbor_max_angle",
)

#: Version of the scene cache files' layout (``ffinet_pyg.data.dataset``); part of the cache key.
#: 1: whole graphs; 2: compact records, edges rebuilt on loading (issue 9).
CACHE_FORMAT = 2

CLS_LOSSES = ("max_margin", "cross_entropy", "soft_cross_entropy")
MODE_RANKINGS = ("probability", "min_risk")
TRAJECTORY_ANCHORS = ("none", "constant_velocity", "lane_paths")
#: Fields that change only how a trained model's output is decoded, not its weights: a
#: checkpoint may be run with other values of these (``--mode-ranking``).
DECODE_FIELDS = ("mode_ranking",)

#: The paper's own reading of every field whose default departs from it (``docs/design.md``,
#: "Departures from the paper", says why for each). ``--paper-faithful`` on the command line
#: starts from these.
PAPER_FAITHFUL: Dict[str, Any] = dict(
    position_scale=1.0, rel_pos_scale=1.0, endpoint_scale=1.0, interaction_residual=False,
    predictor_input_norm=False,
    lane_relative=False, use_object_type=False, cls_loss="max_margin", joint_weight=0.0,
    mode_ranking="probability", heading_window=1, trajectory_points=0, trajectory_anchor="none",
    kinematic_start=0, ema_decay=0.0, young_track_rate=0.0, score_init_offset=False,
)

#: What a checkpoint written before these fields existed was trained with.
LEGACY_VALUES: Dict[str, Any] = dict(PAPER_FAITHFUL, lane_neighbor_filter=False, off_lane_types=(), anchor_startup_steps=0)
