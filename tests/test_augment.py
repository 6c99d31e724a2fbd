"""Young-track augmentation (``ffinet_pyg/augment.py``): the cut against a per-agent loop, the focal
agent and short tracks left alone, the kept lane-path anchors equal to a fresh walk over the cut
histories, and the off-lane anchor modes equal to the lane-paths baseline's."""

import dataclasses

import pytest
import torch

from ffinet_pyg.augment import (FOCAL_CATEGORY, cut_histories, history_noise_scales, jitter_histories,
                               tracker_error_matrix, young_track_lengths)
from ffinet_pyg.baselines import LanePaths, constant_velocity_modes
from ffinet_pyg.config import ConfigError, FFINetConfig
from ffinet_pyg.data.av2_reader import OBJECT_TYPES
from ffinet_pyg.modules.predictor import anchor_windows, lane_path_anchor

PED = OBJECT_TYPES.index("pedestrian")


@pytest.fixture(scope="module")
def scenes(sample_dir, tmp_path_factory):
    """The real sample (pedestrians, vehicles, fragments) and two synthetic scenes, as graphs."""
    from ffinet_pyg.data.dataset import process_scene
    from ffinet_pyg.data.synthetic import write_synthetic_scenario

    cfg = FFINetConfig()
    root = tmp_path_factory.mktemp("young")
    graphs = [process_scene(sample_dir, cfg)]
    for i in range(2):
        write_synthetic_scenario(root, f"syn-{i}", seed=i, num_agents=12, num_roads=3, segments_per_lane=5)
        graphs.append(process_scene(root / f"syn-{i}", cfg))
    return cfg, graphs


def batch_of(graphs, cfg, anchors=True):
    from torch_geometric.data import Batch

    from ffinet_pyg.data.dataset import attach_lane_anchors

    graphs = [g.clone() for g in graphs]
    if anchors:
        attach_lane_anchors(graphs, cfg)
    return Batch.from_data_list(graphs)


def test_cut_keeps_the_last_steps_of_each_cut_agent(scenes):
    cfg, graphs = scenes
    cfg = dataclasses.replace(cfg, young_track_rate=0.6)
    batch = batch_of(graphs, cfg)
    agent = batch["agent"]
    before = {k: agent[k].clone() for k in ("x", "x_mask", "pos", "heading", "y", "y_mask", "lane_anchor")}
    torch.manual_seed(3)
    lengths = young_track_lengths(agent, cfg)
    torch.manual_seed(3)
    count = cut_histories(batch, cfg)
    assert count == int((lengths > 0).sum()) > 0
    steps = agent.x.size(1)
    for i in range(agent.num_nodes):
        mask, x = before["x_mask"][i], before["x"][i]
        seen = mask.nonzero().view(-1)
        age = steps - int(seen[0]) if len(seen) else 0
        L = int(lengths[i])
        if L == 0:                                    # left alone
            assert torch.equal(agent.x_mask[i], mask) and torch.equal(agent.x[i], x)
            continue
        assert int(agent.category[i]) != FOCAL_CATEGORY
        assert 1 <= L <= cfg.young_track_steps and age > L
        keep = torch.arange(steps) >= steps - L
        assert torch.equal(agent.x_mask[i], mask & keep)
        assert torch.equal(agent.x[i], torch.where(keep[:, None], x, torch.zeros_like(x)))
    for k in ("pos", "heading", "y", "y_mask"):     # what the cut leaves alone
        assert torch.equal(agent[k], before[k]), k
    # the focal agents are all there and whole
    focal = agent.category == FOCAL_CATEGORY
    assert focal.sum() == len(graphs) and (lengths[focal] == 0).all()


@pytest.mark.parametrize("variant", ["default", "ramp speed profile", "wide windows, pedestrians on lanes"])
def test_lane_anchors_after_the_cut_are_a_fresh_walk_of_the_cut_histories(scenes, variant):
    cfg, graphs = scenes
    cfg = dataclasses.replace(cfg, young_track_rate=1.0)
    if variant == "ramp speed profile":
        cfg = dataclasses.replace(cfg, anchor_speed_profile="ramp")
    elif variant != "default":          # windows of 5 and 10 steps that a cut would change: not cut
        cfg = dataclasses.replace(cfg, anchor_window=5, off_lane_types=())
    batch = batch_of(graphs, cfg)
    agent = batch["agent"]
    full = anchor_windows(agent, cfg)
    torch.manual_seed(0)
    lengths = young_track_lengths(agent, cfg)
    torch.manual_seed(0)
    assert cut_histories(batch, cfg) > 0
    windows = anchor_windows(agent, cfg)
    if not variant.startswith("wide"):
        assert ((lengths > 0) & (full > 1) & (agent.object_type == PED)).any(), "no pedestrian's window was cut"
    else:
        assert not ((lengths > 0) & (full > 1)).any() and torch.equal(windows, full)
    fresh = lane_path_anchor(batch, cfg.num_future_steps, cfg.num_modes, cfg.lane_dilations, windows,
                             cfg.off_lane_types, cfg.anchor_speed_profile)
    assert torch.allclose(agent.lane_anchor, fresh, atol=1e-4)


def test_kept_graphs_are_not_written_into(scenes):
    cfg, graphs = scenes
    cfg = dataclasses.replace(cfg, young_track_rate=1.0)
    batch = batch_of(graphs, cfg)
    agent = batch["agent"]
    x, mask, anchor = agent.x, agent.x_mask, agent.lane_anchor
    copies = x.clone(), mask.clone(), anchor.clone()
    cut_histories(batch, cfg)
    assert torch.equal(x, copies[0]) and torch.equal(mask, copies[1]) and torch.equal(anchor, copies[2])
    assert not torch.equal(agent.x_mask, mask)


def test_rate_zero_does_nothing_and_lengths_span_their_range(scenes):
    cfg, graphs = scenes
    batch = batch_of(graphs, cfg, anchors=False)
    x = batch["agent"].x.clone()
    assert cut_histories(batch, dataclasses.replace(cfg, young_track_rate=0.0)) == 0 and torch.equal(batch["agent"].x, x)
    cfg = dataclasses.replace(cfg, young_track_rate=1.0, young_track_steps=4)
    torch.manual_seed(0)
    seen = torch.cat([young_track_lengths(batch["agent"], cfg) for _ in range(50)])
    assert set(seen[seen > 0].tolist()) == {1, 2, 3, 4}


@pytest.mark.parametrize("profile", ["constant", "ramp"])
def test_off_lane_modes_are_the_lane_paths_baselines(scenes, profile):
    cfg, graphs = scenes
    data = graphs[0]
    ped = data["agent"].object_type == PED
    assert ped.sum() >= 2
    torch.manual_seed(0)
    velocity = torch.randn(data["agent"].num_nodes, 2) * 0.2
    modes = LanePaths(cfg.num_future_steps, cfg.lane_dilations, 6, cfg.off_lane_types, profile).modes(data, velocity)
    ours = constant_velocity_modes(velocity, cfg.num_future_steps, 6, profile)
    assert torch.allclose(modes[ped].float(), ours[ped], atol=1e-4)
    with pytest.raises(ValueError, match="1 to 6 modes"):
        constant_velocity_modes(velocity, 60, 7)


def test_config_bounds():
    with pytest.raises(ConfigError, match="young_track_rate"):
        FFINetConfig(young_track_rate=1.5)
    with pytest.raises(ConfigError, match="young_track_steps"):
        FFINetConfig(young_track_steps=0)
    with pytest.raises(ConfigError, match="young_track_steps"):
        FFINetConfig(young_track_steps=50)


def test_anchor_window_leaves_out_the_start_up_steps():
    cfg = FFINetConfig(anchor_window=1, pedestrian_anchor_window=10, anchor_startup_steps=15)
    steps = cfg.num_hist_steps - 1
    ages = [0, 1, 15, 16, 20, 25, 26, steps]
    x_mask = torch.zeros(2 * len(ages), steps, dtype=torch.bool)
    for i, age in enumerate(ages * 2):
        if age:
            x_mask[i, steps - age] = True           # first observed step; gaps after it do not matter
            x_mask[i, -1] = True
    types = torch.tensor([PED] * len(ages) + [0] * len(ages))
    store = {"x": torch.zeros(len(types), steps, 2), "x_mask": x_mask, "object_type": types}

    class Store(dict):
        __getattr__ = dict.__getitem__

    got = anchor_windows(Store(store), cfg).tolist()
    want = [min(10, max(1, a - 15)) for a in ages] + [1] * len(ages)
    assert got == want
    off = anchor_windows(Store(store), dataclasses.replace(cfg, anchor_startup_steps=0)).tolist()
    assert off == [10] * len(ages) + [1] * len(ages)


# ------------------------------------------------------------------ a tracker's error (history_noise)
def _moving_average_ar1_covariance(steps: int, rho: float, w: int) -> torch.Tensor:
    """The exact covariance of unit stationary AR(1) noise averaged over w steps, scaled to unit
    variance: cov(k) = sum_ij rho^|k + i - j| / w^2, over the variance cov(0)."""
    i = torch.arange(w, dtype=torch.float64)
    k = torch.arange(steps, dtype=torch.float64)
    lag = (k[:, None, None] + i[None, :, None] - i[None, None, :]).abs()
    cov = (rho ** lag).sum((1, 2)) / w ** 2
    cov = cov / cov[0]
    idx = (torch.arange(steps)[:, None] - torch.arange(steps)[None, :]).abs()
    return cov[idx]


@pytest.mark.parametrize("rho, w", [(0.87, 9), (0.5, 1), (0.0, 4)])
def test_tracker_error_matrix_has_the_simulators_covariance(rho, w):
    m = tracker_error_matrix(50, rho, w)
    assert torch.allclose(m @ m.T, _moving_average_ar1_covariance(50, rho, w), atol=1e-9)
    # and the simulator's own draws agree with it
    import numpy as np

    from ffinet_pyg.sim.recording import tracker_error

    draws = torch.as_tensor(tracker_error(np.random.default_rng(0), (20000, 50), 1.0, rho, w))
    emp = draws.T.cov()
    assert (emp - m @ m.T).abs().max() < 0.05


def test_jitter_matches_a_per_agent_reference(scenes):
    cfg, graphs = scenes
    cfg = dataclasses.replace(cfg, history_noise=0.4, history_noise_rate=0.7)
    batch = batch_of(graphs, cfg)
    agent = batch["agent"]
    before = {k: agent[k].clone() for k in ("x", "x_mask", "pos", "heading", "y", "y_mask")}
    torch.manual_seed(5)
    sigma = history_noise_scales(agent, cfg)
    noisy = (sigma > 0).nonzero().view(-1).tolist()
    eps = torch.randn(len(noisy), tracker_error_matrix(agent.x.size(1) + 1, 0.87, 9).size(1), 2)
    torch.manual_seed(5)
    assert jitter_histories(batch, cfg) == len(noisy) > 0
    assert "lane_anchor" not in agent                       # walked again by the model, from the noisy steps
    m = tracker_error_matrix(agent.x.size(1) + 1, cfg.history_noise_correlation, cfg.history_noise_smoothing).float()
    row = {i: j for j, i in enumerate(noisy)}
    for i in range(agent.num_nodes):
        x, mask = before["x"][i], before["x_mask"][i]
        if i not in row:
            assert torch.equal(agent.x[i], x)
            continue
        err = sigma[i] * (m @ eps[row[i]])                  # [T, 2] position errors
        want = torch.where(mask[:, None], x + (err[1:] - err[:-1]), x)
        assert torch.allclose(agent.x[i], want, atol=1e-5)
        limit = cfg.history_noise * (cfg.history_noise_pedestrian if int(agent.object_type[i]) == PED else 1.0)
        assert 0 < float(sigma[i]) <= limit
    for k in ("x_mask", "pos", "heading", "y", "y_mask"):  # what the error leaves alone
        assert torch.equal(agent[k], before[k]), k
    # the focal agents may be drawn too
    torch.manual_seed(0)
    focal = agent.category == FOCAL_CATEGORY
    assert (history_noise_scales(agent, dataclasses.replace(cfg, history_noise_rate=1.0))[focal] > 0).all()


def test_jitter_off_does_nothing_and_never_writes_into_kept_graphs(scenes):
    cfg, graphs = scenes
    batch = batch_of(graphs, cfg)
    agent = batch["agent"]
    x = agent.x
    copy = x.clone()
    assert jitter_histories(batch, cfg) == 0 and agent.x is x and "lane_anchor" in agent   # default: off
    assert jitter_histories(batch, dataclasses.replace(cfg, history_noise=0.3, history_noise_rate=0.0)) == 0
    assert jitter_histories(batch, dataclasses.replace(cfg, history_noise=0.3, history_noise_rate=1.0)) > 0
    assert torch.equal(x, copy) and not torch.equal(agent.x, copy)


def test_jitter_config_bounds():
    for field, bad in [("history_noise", -0.1), ("history_noise_rate", 1.5), ("history_noise_pedestrian", -1.0),
                       ("history_noise_correlation", 1.0), ("history_noise_smoothing", 0)]:
        with pytest.raises(ConfigError, match=field):
            FFINetConfig(**{field: bad})
