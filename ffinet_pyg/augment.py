r"""Training-time augmentation of histories: young tracks (:func:`cut_histories`) and a tracker's
error (:func:`jitter_histories`). Futures, current positions, headings and edges never change.

**Young tracks**: training agents whose history is cut back to a track's first steps.

A real tracker starts a track whenever an object comes into view or out of an occlusion, so many
agents at the current step have been seen for a second or less. On the three shared real Argoverse 2
scenes 8 of 35 moving vehicles and 3 of 8 moving pedestrians with a future hold at most 15 observed
history steps; on the simulated validation split (generator version 7) 12 % and 8 %. A model that
sees few young tracks learns little about them, and a young track is where its forecast went most
wrong (``docs/measurements.md``, "young tracks").

:func:`cut_histories` turns, with probability ``young_track_rate``, each training agent other than
the focal one into a young track: it keeps only its last :math:`L` history step vectors
:math:`\mathbf{z}^t_i, a^t_i` (:math:`t > T - 1 - L`), :math:`L` drawn uniformly from
:math:`1, \dots,` ``young_track_steps`` (15), and clears the rest of
:math:`[\mathbf{z}^t_i, a^t_i]` as if the agent had not been seen then. Its current position,
heading, future and edges stay as they are: only what the history encoder and the anchor read
changes. An agent whose observed history is already that short is left alone. The focal agent is
never cut, since Argoverse 2 observes it for the whole window.

The anchor (``trajectory_anchor``) averages an agent's last :math:`W_i` valid step vectors, a
window that depends on its type and its track's age
(:func:`~ffinet_pyg.modules.predictor.anchor_windows`), and kept graphs hold their lane-path
anchors computed once from the full history (``lane_anchor``). So that an anchor never reads steps
the cut history no longer has:

* agents of the ``off_lane_types`` (pedestrians by default) are cut to any :math:`L`, and their
  kept anchor is remade from the cut history: the lane-path anchor of an agent without a lane is
  constant velocity and its speed variants
  (:func:`~ffinet_pyg.baselines.constant_velocity_modes`);
* other agents are cut only where their window is one step (vehicles by default, whose anchor
  reads the last step vector, which every cut keeps), so their lane paths stay as they are.

**A tracker's error** (:func:`jitter_histories`, ``history_noise``; off by default: at 0.3 m it cost the
first-ranked mode on real traffic, ``docs/measurements.md``, twenty-second session). Real trackers
differ from one another and from track to track: on the shared real scenes the settled jitter of
stationary objects spans 0.01-0.16 m (p10-p90), the simulator's 0.02-0.10 m (``sim stats``). With
probability ``history_noise_rate`` a training agent's observed positions get a further error
:math:`\mathbf{n}^t_i = \sigma_i\,\mathbf{e}^t_i` with :math:`\sigma_i = u_i\,\sigma` (:math:`u_i`
uniform in [0, 1], :math:`\sigma` = ``history_noise``, times ``history_noise_pedestrian`` for
pedestrians) and :math:`\mathbf{e}_i` per axis the simulator's tracker error of unit marginal
standard deviation: AR(1) noise of step correlation ``history_noise_correlation`` averaged over
``history_noise_smoothing`` steps (:func:`tracker_error_matrix`). The model reads step vectors, so
only differences reach it: :math:`\mathbf{z}^t_i \leftarrow \mathbf{z}^t_i + R_i^\top(\mathbf{n}^{t}_i -
\mathbf{n}^{t-1}_i)` where :math:`a^t_i = 1` (the error is isotropic, so its rotation into the agent frame
is drawn directly). The current position and the future targets stay: the model learns to forecast from
a noisier past what truly happened. Every agent may be drawn, the focal one too. Kept lane-path anchors
(``lane_anchor``) were walked from the recorded last step vectors, so a batch with any noisy agent drops
them and the model walks its anchors from the noisy histories, as it would on a real scene (about 7 %
of a CPU training step at batch 32).

Training only: validation, evaluation and prediction see every history as it was recorded.
"""

from __future__ import annotations

import functools

import torch
from torch import Tensor

from .baselines import constant_velocity_modes, object_type_indices
from .config import FFINetConfig
from .data.av2_reader import FOCAL_TRACK, OBJECT_TYPES
from .modules.predictor import anchor_windows, constant_velocity_anchor, track_age

#: the focal agent's category (av2's FOCAL_TRACK): never cut
FOCAL_CATEGORY = FOCAL_TRACK


def off_lane(agent, cfg: FFINetConfig) -> Tensor:
    """``[N]`` bool: agents of the ``off_lane_types``, whose lane-path anchor is constant velocity."""
    return torch.isin(agent.object_type, object_type_indices(cfg.off_lane_types).to(agent.object_type.device))


def young_track_lengths(agent, cfg: FFINetConfig) -> Tensor:
    """``[N]`` long: the history step vectors each agent keeps, drawn from torch's global generator
    (module docstring); 0 for an agent left as it is."""
    x_mask = agent.x_mask
    n, steps = x_mask.shape
    device = x_mask.device
    hi = min(cfg.young_track_steps, steps)
    windows = anchor_windows(agent, cfg)
    draw = 1 + torch.floor(torch.rand(n, device=device) * hi).long()
    pick = torch.rand(n, device=device) < cfg.young_track_rate
    if "category" in agent:
        pick &= agent.category != FOCAL_CATEGORY
    pick &= (off_lane(agent, cfg) | (windows <= 1)) & (track_age(x_mask) > draw)
    return torch.where(pick, draw, torch.zeros_like(draw))


def cut_histories(batch, cfg: FFINetConfig) -> int:
    """Cut the histories of a training batch in place (module docstring); returns how many agents
    were cut. Tensors are replaced, never written into, so a graph kept in memory that shares them
    keeps its own."""
    if cfg.young_track_rate <= 0:
        return 0
    agent = batch["agent"]
    keep_steps = young_track_lengths(agent, cfg)
    cut = keep_steps > 0
    count = int(cut.sum())
    if count == 0:
        return 0
    steps = agent.x.size(1)
    step = torch.arange(steps, device=agent.x.device)
    hidden = cut[:, None] & (step[None, :] < (steps - keep_steps)[:, None])          # [N, T-1]
    agent.x_mask = agent.x_mask & ~hidden
    agent.x = agent.x.masked_fill(hidden.unsqueeze(-1), 0.0)
    if "lane_anchor" in agent and cfg.trajectory_anchor == "lane_paths":
        # only off-lane agents' windows can reach past a cut (young_track_lengths): remake theirs
        redo = cut & off_lane(agent, cfg)
        if bool(redo.any()):
            windows = anchor_windows(agent, cfg)                    # of the cut histories
            velocity = constant_velocity_anchor(agent.x[redo], agent.x_mask[redo], 1, windows[redo])[:, 0]
            anchor = agent.lane_anchor.clone()
            anchor[redo] = constant_velocity_modes(velocity, anchor.size(2), anchor.size(1),
                                                   cfg.anchor_speed_profile).to(anchor.dtype)
            agent.lane_anchor = anchor
    return count


@functools.lru_cache(maxsize=8)
def tracker_error_matrix(steps: int, rho: float, smoothing: int) -> Tensor:
    r"""``[steps, S]`` float64: :math:`M` such that :math:`M\,\boldsymbol\epsilon`, for
    :math:`\boldsymbol\epsilon \sim \mathcal{N}(0, I_S)`, is stationary AR(1) noise (coefficient
    ``rho``) averaged over ``smoothing`` centred steps and scaled to unit marginal standard deviation:
    the simulator's tracker error (:func:`ffinet_pyg.sim.recording.tracker_error`) as one linear map,
    so that a batch draws it with one matrix product."""
    w = max(1, int(smoothing))
    pad = w // 2
    size = steps + 2 * pad
    t = torch.arange(size, dtype=torch.float64)
    lag = t[:, None] - t[None, :]
    ar = torch.where(lag >= 0, rho ** lag.clamp(min=0), torch.zeros(()).double())
    ar[:, 1:] *= (1.0 - rho * rho) ** 0.5                 # out_0 = e_0; out_t = rho out_(t-1) + sqrt(1 - rho^2) e_t
    out = size - w + 1                                     # out_t = mean(raw_t .. raw_(t+w-1))
    cols = torch.arange(out)[:, None] + torch.arange(w)[None, :]
    mean = torch.zeros(out, size, dtype=torch.float64).scatter_(1, cols, 1.0 / w)
    m = (mean @ ar)[:steps]
    return m / m.pow(2).sum(1, keepdim=True).sqrt()       # unit marginal std at every step


def history_noise_scales(agent, cfg: FFINetConfig) -> Tensor:
    r"""``[N]`` float: each agent's :math:`\sigma_i` in metres (module docstring), drawn from torch's
    global generator; 0 for an agent left as it is."""
    n = agent.x.size(0)
    device = agent.x.device
    u = torch.rand(n, device=device)
    pick = torch.rand(n, device=device) < cfg.history_noise_rate
    sigma = torch.full((n,), cfg.history_noise, device=device)
    if "object_type" in agent:
        ped = agent.object_type == OBJECT_TYPES.index("pedestrian")
        sigma = torch.where(ped, sigma * cfg.history_noise_pedestrian, sigma)
    return torch.where(pick, u * sigma, torch.zeros_like(sigma))


def jitter_histories(batch, cfg: FFINetConfig) -> int:
    """Add a tracker's error to the histories of a training batch in place (module docstring);
    returns how many agents got one. Tensors are replaced, never written into."""
    if cfg.history_noise <= 0 or cfg.history_noise_rate <= 0:
        return 0
    agent = batch["agent"]
    sigma = history_noise_scales(agent, cfg)
    noisy = sigma > 0
    count = int(noisy.sum())
    if count == 0:
        return 0
    x, mask = agent.x, agent.x_mask
    steps = x.size(1) + 1                                                    # positions 0 .. T-1
    m = tracker_error_matrix(steps, cfg.history_noise_correlation, cfg.history_noise_smoothing)
    m = m.to(device=x.device, dtype=torch.float32)
    eps = torch.randn(count, m.size(1), 2, device=x.device)
    err = torch.einsum("ts,nsc->ntc", m, eps) * sigma[noisy, None, None]     # [n, T, 2]
    step_err = (err[:, 1:] - err[:, :-1]) * mask[noisy].unsqueeze(-1)        # [n, T-1, 2]
    out = x.clone()
    out[noisy] = (x[noisy].float() + step_err).to(x.dtype)
    agent.x = out
    if "lane_anchor" in agent:
        del agent.lane_anchor            # walked from the recorded steps: the model walks the noisy ones
    return count
