r"""FFINet: the whole network (paper Fig. 2), one forward pass for every agent of a batch.

Data path::

    agent.x, x_mask ──TrajectoryEncoder──> e^v_i ─┐                 ┌─> FutureFeedback ─> f_i ─┐
    lane.x, attrs ───LaneVectorEncoder──> e^v_ξ ──┼─ (+ e^p) ─> ObservationInteraction ─> o_i, o_ξ
    agent.pos, lane.pos ─MLP^1─> z^p ─CurrentFusion─> e^p ─┘                                 │
                                                            GlobalFusion(f_i, o_ξ) ─> g_i ─> Predictor

Beyond the paper (each one flag away, see :data:`~ffinet_pyg.config.PAPER_FAITHFUL`): inputs in
metres are divided by fixed lengths (``position_scale``, ``rel_pos_scale``, ``endpoint_scale``),
relative interaction blocks are residual, L2L edges carry their relative terms, an object-type
embedding joins :math:`\mathbf{e}^v_i`, trajectories are cubic B-splines, and mode :math:`k` is a
residual on the agent's :math:`k`-th lane path (``trajectory_anchor``, ``modules/predictor.py``).

Outputs are in each agent's own frame; :meth:`FFINetOutput.to_scene` and
:meth:`FFINetOutput.to_city` map them back with what the graph kept.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch
from torch import Tensor, nn

from .config import FFINetConfig
from .data.av2_reader import OBJECT_TYPES
from .data.graph import L2L
from .geometry import rotate
from .modules.current_fusion import CurrentFusion
from .modules.encoders import LaneVectorEncoder, TrajectoryEncoder
from .modules.future_feedback import FutureFeedback
from .modules.interaction import GlobalFusion, ObservationInteraction
from .modules.predictor import (MultiModalPredictor, anchor_windows, constant_velocity_anchor, kinematic_start,
                                lane_path_anchor, rank_min_risk)
from .nn.lane_gcn import LaneAdjacency, LaneGCNConv, lane_edge_attr
from .nn.mlp import MLP1


@dataclass
class FFINetOutput:
    """Predictions for every agent of a batch, in the agent frame.

    ``FFINet.forward`` gives the predictor's own scores, in training and in eval alike;
    :meth:`FFINet.decode` then ranks them by ``config.mode_ranking`` (``"min_risk"``: the mode of
    least expected endpoint error holds the top score) for metrics, submissions and figures."""

    traj: Tensor                  # [N, K, T_p, 2]
    logits: Tensor                # [N, K] mode scores
    init_traj: Optional[Tensor]   # [N, T_p, 2] initial prediction (None without future feedback)

    def float(self) -> "FFINetOutput":
        """The same output in float32 (what losses and metrics take after a mixed-precision forward)."""
        init = self.init_traj.float() if self.init_traj is not None else None
        return FFINetOutput(self.traj.float(), self.logits.float(), init)

    @property
    def prob(self) -> Tensor:
        return torch.softmax(self.logits, -1)

    def to_scene(self, data, traj: Optional[Tensor] = None) -> Tensor:
        """Agent-frame points ``[N, ..., 2]`` (default: ``traj``) to the scene frame."""
        traj = self.traj if traj is None else traj
        a = data["agent"]
        extra = (slice(None),) + (None,) * (traj.dim() - 2)
        return rotate(traj, a.heading[extra]) + a.pos[extra]

    def to_city(self, data, traj: Optional[Tensor] = None) -> Tensor:
        """Agent-frame points to city coordinates (float64, exact to float32 rounding)."""
        scene = self.to_scene(data, traj).double()
        a = data["agent"]
        batch = a.batch if hasattr(a, "batch") else torch.zeros(a.num_nodes, dtype=torch.long, device=scene.device)
        extra = (slice(None),) + (None,) * (scene.dim() - 2)
        theta = data.theta.view(-1)[batch][extra]
        origin = data.origin.view(-1, 2)[batch][extra]
        return rotate(scene, theta) + origin


class FFINet(nn.Module):
    """FFINet as configured by :class:`FFINetConfig`: the paper's architecture, with the departures of
    :data:`~ffinet_pyg.config.PAPER_FAITHFUL` on by default (``FFINetConfig.paper_faithful()`` turns them off)."""

    def __init__(self, config: Optional[FFINetConfig] = None) -> None:
        super().__init__()
        self.config = cfg = config or FFINetConfig()
        h, norm, rel = cfg.hidden, cfg.norm, cfg.use_relative
        lane_edge_dim = 4 if cfg.lane_relative and cfg.use_relative else 0   # "w/o relatives" drops them too
        block = dict(residual=cfg.interaction_residual, pos_scale=cfg.rel_pos_scale)
        self.trajectory_encoder = TrajectoryEncoder(3, cfg.num_hist_steps - 1, h, cfg.actor_channels)
        if cfg.use_object_type:
            self.object_type = nn.Embedding(len(OBJECT_TYPES), h)
        self.lane_encoder = LaneVectorEncoder(h, cfg.num_lane_relations, cfg.lane_encoder_layers, norm, lane_edge_dim)
        if cfg.use_current_positions:
            self.agent_position_encoder = MLP1(2, h, norm)
            self.lane_position_encoder = MLP1(2, h, norm)
            self.current_fusion = CurrentFusion(h, cfg.current_fusion, norm)
        self.observation = ObservationInteraction(h, cfg.num_lane_relations, cfg.l2l_layers, rel, norm,
                                                  lane_edge_dim=lane_edge_dim, **block)
        if cfg.use_future_feedback:
            self.future_feedback = FutureFeedback(h, cfg.num_future_steps, cfg.use_feedback,
                                                  cfg.use_future_interaction, cfg.use_feedforward, rel, norm,
                                                  actor_channels=cfg.actor_channels,
                                                  trajectory_points=cfg.control_points,
                                                  rest_start=cfg.kinematic_steps > 0, **block)
        if cfg.use_global_fusion:
            self.global_fusion = GlobalFusion(h, cfg.num_lane_relations, cfg.l2l_layers, rel, norm,
                                              lane_edge_dim=lane_edge_dim, **block)
        # between stages, training only; no parameters, so checkpoints are the same either way
        self.dropout = nn.Dropout(cfg.dropout) if cfg.dropout > 0 else nn.Identity()
        self.predictor = MultiModalPredictor(h, cfg.num_modes, cfg.num_future_steps, norm, cfg.endpoint_scale,
                                             cfg.predictor_input_norm, cfg.control_points,
                                             cfg.score_mode_embedding, rest_start=cfg.kinematic_steps > 0,
                                             score_steps=cfg.score_steps, init_offset=cfg.score_reads_init)

    def forward(self, data) -> FFINetOutput:
        cfg = self.config
        agent, lane = data["agent"], data["lane"]
        seq = torch.cat([agent.x, agent.x_mask.unsqueeze(-1).to(agent.x.dtype)], -1)   # [z^t, a^t]
        e_v = self.trajectory_encoder(seq)                                             # e^v_i
        if cfg.use_object_type:
            e_v = e_v + self.object_type(agent.object_type)
        l2l = data[L2L]
        # the lane topology as one sparse [N_lane * R, N_lane] matrix, shared by every LaneGCN layer
        adj = LaneAdjacency.build(l2l.edge_index, l2l.relation, lane.num_nodes, cfg.num_lane_relations)
        l2l_sum = None                                                                 # Σ_ζ [Δp_ξζ, θ_ξζ] per relation
        if cfg.lane_relative and cfg.use_relative:
            attr = lane_edge_attr(lane.pos, lane.heading, l2l.edge_index, cfg.rel_pos_scale)
            l2l_sum = LaneGCNConv.sum_edge_terms(attr, l2l.edge_index, l2l.relation, lane.num_nodes,
                                                 cfg.num_lane_relations)
        lane_graph = dict(edge_sum=l2l_sum, adj=adj)
        e_v_lane = self.lane_encoder(lane, l2l.edge_index, l2l.relation, **lane_graph)  # e^v_ξ
        e_agent, e_lane = e_v, e_v_lane
        if cfg.use_current_positions:
            dtype = self.agent_position_encoder.lin1.weight.dtype
            z_agent = self.agent_position_encoder((agent.pos / cfg.position_scale).to(dtype))  # z^p_i
            z_lane = self.lane_position_encoder((lane.pos / cfg.position_scale).to(dtype))     # z^p_ξ
            p_agent, p_lane = self.current_fusion(z_agent, z_lane, data)               # e^p
            e_agent, e_lane = e_agent + p_agent, e_lane + p_lane                       # Eq. 9
        o_agent, o_lane = self.observation(self.dropout(e_agent), e_lane, data, **lane_graph)   # Eq. 10
        o_agent = self.dropout(o_agent)
        anchor = init_anchor = None                                                   # modes', initial's
        if cfg.trajectory_anchor == "constant_velocity":
            anchor = init_anchor = constant_velocity_anchor(agent.x, agent.x_mask, cfg.num_future_steps,
                                                            anchor_windows(agent, cfg))
            if cfg.kinematic_steps:
                anchor = init_anchor = kinematic_start(anchor, agent.x, agent.x_mask, cfg.kinematic_steps)
        elif cfg.trajectory_anchor == "lane_paths":
            anchor = agent.lane_anchor if "lane_anchor" in agent else None            # kept graphs'
            if anchor is None or tuple(anchor.shape[1:]) != (cfg.num_modes, cfg.num_future_steps, 2):
                anchor = lane_path_anchor(data, cfg.num_future_steps, cfg.num_modes, cfg.lane_dilations,
                                          anchor_windows(agent, cfg), cfg.off_lane_types,
                                          cfg.anchor_speed_profile)                              # a^k_i
            if cfg.kinematic_steps:
                anchor = kinematic_start(anchor, agent.x, agent.x_mask, cfg.kinematic_steps)
            if self.predictor.basis is not None:
                # the B-spline nearest each lane path: every trajectory stays in the basis' span
                anchor = self.predictor.basis.project(anchor)
            init_anchor = anchor[:, 0]
        init = None
        f_agent = o_agent
        if cfg.use_future_feedback:
            f_agent, init = self.future_feedback(e_v, o_agent, data, init_anchor)      # f_i
        g_agent = f_agent
        if cfg.use_global_fusion:
            g_agent, _ = self.global_fusion(f_agent, o_lane, data, **lane_graph)      # g_i
        traj, logits = self.predictor(self.dropout(g_agent), anchor, init)
        return FFINetOutput(traj, logits, init)

    def decode(self, out: FFINetOutput) -> FFINetOutput:
        """The forecast to report: ``out`` with its scores ranked by ``config.mode_ranking``
        (a decoding choice, outside ``forward``, so that a loss never sees ranked scores). With
        ``"min_risk"`` two scores of each agent swap (:func:`~ffinet_pyg.modules.predictor.rank_min_risk`);
        the trajectories and each agent's set of probabilities stay as they are."""
        if self.config.mode_ranking == "min_risk":
            return FFINetOutput(out.traj, rank_min_risk(out.traj, out.logits), out.init_traj)
        return out

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def decode(model: nn.Module, out: FFINetOutput) -> FFINetOutput:
    """``model``'s own decode step (:meth:`FFINet.decode`) through DDP and ``torch.compile``
    wrappers; a model without one (a baseline) reports ``out`` as it is."""
    inner = model
    for attr in ("_orig_mod", "module", "_orig_mod"):      # compile(DDP(model)) or DDP(compile(model))
        inner = getattr(inner, attr, inner)
    step = getattr(inner, "decode", None)
    return step(out) if step is not None else out

