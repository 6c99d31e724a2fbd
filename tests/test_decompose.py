"""Decomposition (paper III-B): agreement with av2, exact restoration, invariance."""

import numpy as np
import pytest
import torch

from ffinet_pyg.config import FFINetConfig
from ffinet_pyg.data import build_scene_graph, decompose, read_map, read_scenario
from ffinet_pyg.data.decompose import (agent_headings, restore_agent_future, restore_agent_history,
                                       restore_lane_points, rotate, scene_to_city)
from helpers import transform_scene

CFG = FFINetConfig()
T = CFG.num_hist_steps


@pytest.fixture(scope="module")
def sample(sample_files):
    scen, lanes = read_scenario(sample_files[0]), read_map(sample_files[1])
    return scen, lanes, decompose(scen, lanes, CFG)


def _av2_tracks_at(ref, step):
    return {t.track_id: t for t in ref.tracks if any(s.timestep == step for s in t.object_states)}


def test_agents_and_current_positions_match_av2(sample, av2_sample):
    _, _, dec = sample
    ref, _ = av2_sample
    current = _av2_tracks_at(ref, T - 1)
    assert sorted(dec.agent["track_id"].tolist()) == sorted(current)
    city = scene_to_city(dec.agent["pos"].astype(np.float32), dec.origin, dec.theta)
    for i, tid in enumerate(dec.agent["track_id"]):
        state = next(s for s in current[tid].object_states if s.timestep == T - 1)
        np.testing.assert_allclose(city[i], state.position, atol=1e-4)
    focal = dec.agent["track_id"].tolist().index(ref.focal_track_id)
    np.testing.assert_allclose(dec.agent["pos"][focal], 0.0, atol=1e-9)
    assert abs(dec.agent["heading"][focal]) < 1e-9


def test_lane_centres_match_av2_centerlines(sample, av2_sample):
    _, lanes, dec = sample
    _, ref = av2_sample
    n = CFG.lane_points - 1
    centre = scene_to_city(dec.lane["pos"].astype(np.float32), dec.origin, dec.theta).reshape(-1, n, 2)
    ends = restore_lane_points(dec.lane["x"].astype(np.float32), dec.lane["pos"].astype(np.float32),
                               dec.lane["heading"].astype(np.float32), dec.origin, dec.theta).reshape(-1, n, 2, 2)
    for k, lid in enumerate(lanes.lane_id.tolist()):
        cl = ref.get_lane_segment_centerline(lid)[:, :2]
        np.testing.assert_allclose(centre[k], 0.5 * (cl[1:] + cl[:-1]), atol=1e-4)
        np.testing.assert_allclose(ends[k, :, 0], cl[:-1], atol=1e-4)
        np.testing.assert_allclose(ends[k, :, 1], cl[1:], atol=1e-4)


def test_restore_gives_back_city_coordinates(sample, av2_sample):
    """decompose -> restore, through the float32 graph, to 1e-4 m."""
    scen, lanes, dec = sample
    ref, _ = av2_sample
    data = build_scene_graph(dec, CFG)
    a = data["agent"]
    origin, theta = data.origin[0].numpy(), float(data.theta[0])
    hist, hist_mask = restore_agent_history(a.x.numpy(), a.x_mask.numpy(), a.pos.numpy(),
                                            a.heading.numpy(), origin, theta)
    fut = restore_agent_future(a.y.numpy(), a.pos.numpy(), a.heading.numpy(), origin, theta)
    tracks = {t.track_id: t for t in ref.tracks}
    restored = 0
    for i, tid in enumerate(a.track_id):
        states = {s.timestep: np.array(s.position) for s in tracks[tid].object_states}
        for t in range(T):
            if hist_mask[i, t]:
                np.testing.assert_allclose(hist[i, t], states[t], atol=1e-4)
                restored += 1
            else:
                assert not all(s in states for s in range(t, T)), "a restorable step was masked"
        for k in range(CFG.num_future_steps):
            assert bool(a.y_mask[i, k]) == ((T + k) in states)
            if a.y_mask[i, k]:
                np.testing.assert_allclose(fut[i, k], states[T + k], atol=1e-4)
    assert restored > 0.5 * len(a.track_id) * T


def test_heading_rule():
    pos = np.array([[[0, 0], [1, 1]], [[0, 0], [0.01, 0]], [[0, 0], [3, 0]]], float)
    valid = np.array([[True, True], [True, True], [False, True]])
    recorded = np.array([[0.0, 2.0], [0.0, 2.0], [0.0, 2.0]])
    np.testing.assert_allclose(agent_headings(pos, valid, recorded, 1, 0.05), [np.pi / 4, 2.0, 2.0])


@pytest.mark.parametrize("angle,shift", [(0.7, (250.0, -1300.0)), (-2.9, (-4000.0, 800.0))])
def test_rotation_translation_invariance(sample, angle, shift):
    scen, lanes, _ = sample
    g1 = build_scene_graph(decompose(scen, lanes, CFG), CFG)
    g2 = build_scene_graph(decompose(*transform_scene(scen, lanes, angle, shift), CFG), CFG)
    for ntype, keys in (("agent", ("x", "y", "pos", "heading")), ("lane", ("x", "pos", "heading"))):
        for key in keys:
            a, b = g1[ntype][key], g2[ntype][key]
            if key == "heading":
                a, b = torch.cos(a - b), torch.ones_like(a)
            torch.testing.assert_close(a, b, atol=1e-4, rtol=0)
    for et in g1.edge_types:
        e1, e2 = g1[et], g2[et]
        assert torch.equal(e1.edge_index, e2.edge_index), et
        if hasattr(e1, "rel_pos"):
            torch.testing.assert_close(e1.rel_pos, e2.rel_pos, atol=1e-4, rtol=0)
            torch.testing.assert_close(torch.cos(e1.rel_heading - e2.rel_heading),
                                       torch.ones_like(e1.rel_heading), atol=1e-6, rtol=0)
    np.testing.assert_allclose(g2.origin[0].numpy(), rotate(g1.origin[0].numpy(), angle) + shift, atol=1e-6)


def test_heading_window_keeps_a_jittering_parked_object_on_its_recorded_heading():
    """Tracker jitter (correlated, a few centimetres a step) on an object that stands still: one step
    back, a jitter step above 5 cm turns its frame; over the default 5-step window the chord stays
    short and the recorded heading holds. A mover's frame follows its motion with either."""
    from ffinet_pyg.config import FFINetConfig

    t = 49
    pos = np.zeros((2, 50, 2))
    pos[0, t - 1], pos[0, t] = [0.0, 0.0], [0.0, 0.06]          # parked: one 6 cm jitter step sideways
    pos[1, :, 0] = np.arange(50) * 0.8                           # moving along +x at 8 m/s
    valid = np.ones((2, 50), bool)
    recorded = np.full((2, 50), 0.3)
    one = agent_headings(pos, valid, recorded, t, 0.05, window=1)
    five = agent_headings(pos, valid, recorded, t, 0.05, window=FFINetConfig().heading_window)
    assert one[0] == pytest.approx(np.pi / 2) and five[0] == pytest.approx(0.3)     # jitter vs recorded
    assert one[1] == pytest.approx(0.0) and five[1] == pytest.approx(0.0)
    assert FFINetConfig().heading_window == 5 and FFINetConfig.paper_faithful().heading_window == 1
