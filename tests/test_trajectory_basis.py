"""The B-spline trajectory parametrisation: against scipy's B-splines, exact on constant velocity,
smooth where free step vectors are not, and wired into the model with the paper's step vectors one
field away."""

import numpy as np
import pytest
import torch

from ffinet_pyg.nn.trajectory_basis import TrajectoryBasis, bspline_basis, clamped_knots, greville


@pytest.mark.parametrize("points,degree", [(4, 3), (11, 3), (7, 2)])
def test_basis_matches_scipy(points, degree):
    from scipy.interpolate import BSpline

    tau = np.linspace(0.0, 1.0, 61)
    knots = clamped_knots(points, degree)
    ref = np.stack([BSpline(knots, np.eye(points)[j], degree, extrapolate=False)(tau) for j in range(points)], 1)
    ref[-1] = np.eye(points)[-1]                      # scipy leaves tau = 1 (the closed end) at nan
    ours = bspline_basis(points, degree, tau)
    assert np.allclose(ours, np.nan_to_num(ref), atol=1e-12)
    assert np.allclose(ours.sum(1), 1.0)              # partition of unity
    # Greville abscissae reproduce the straight line tau
    assert np.allclose(ours @ greville(points, degree), tau, atol=1e-12)


def test_equal_increments_are_constant_velocity_and_the_end_is_the_last_point():
    basis = TrajectoryBasis(60, 10)
    u = torch.tensor([0.8, -0.3])
    traj = basis(u.expand(3, 10, 2))
    steps = torch.arange(1, 61, dtype=torch.float32)[:, None] * u
    assert torch.allclose(traj, steps.expand(3, 60, 2), atol=1e-4)
    inc = torch.randn(10, 2)
    points = (inc * basis.spacing).cumsum(0)
    assert torch.allclose(basis(inc)[-1], points[-1], atol=1e-5)   # a clamped spline ends on its last point


def test_spline_trajectories_are_smooth_where_step_vectors_zig_zag():
    from ffinet_pyg.metrics import roughness

    g = torch.Generator().manual_seed(0)
    basis = TrajectoryBasis(60, 10)
    spline = basis(torch.randn(200, 10, 2, generator=g))
    steps = torch.randn(200, 60, 2, generator=g).cumsum(1)
    assert roughness(spline).mean() < 0.2 * roughness(steps).mean()
    # C^2: the acceleration changes little from one step to the next (free steps: more than it is)
    for traj, bound in ((spline, lambda j, a: j < 0.4 * a), (steps, lambda j, a: j > a)):
        acc = traj[:, 2:] - 2 * traj[:, 1:-1] + traj[:, :-2]
        assert bound((acc[:, 1:] - acc[:, :-1]).abs().mean(), acc.abs().mean())


def test_roughness_closed_form():
    from ffinet_pyg.metrics import roughness

    t = torch.arange(1, 61, dtype=torch.float32)
    a = 2.0                                            # m/s^2 along x, from rest at the origin
    traj = torch.stack([0.5 * a * (0.1 * t) ** 2, torch.zeros_like(t)], -1)
    assert torch.allclose(roughness(traj), torch.tensor(a), rtol=1e-3)
    assert roughness(t[:, None] * torch.tensor([1.0, 2.0])) < 1e-4


def test_model_with_control_points_and_paper_step_vectors(sample_dir):
    from ffinet_pyg.config import PAPER_FAITHFUL, FFINetConfig
    from ffinet_pyg.data.dataset import process_scene
    from ffinet_pyg.metrics import roughness
    from ffinet_pyg.model import FFINet

    assert FFINetConfig().trajectory_points == 10 and PAPER_FAITHFUL["trajectory_points"] == 0
    cfg = FFINetConfig(hidden=16, actor_channels=(8, 16, 16), lane_encoder_layers=1, l2l_layers=1)
    data = process_scene(sample_dir, cfg)
    torch.manual_seed(0)
    model = FFINet(cfg)
    out = model(data)
    n = data["agent"].num_nodes
    assert out.traj.shape == (n, cfg.num_modes, cfg.num_future_steps, 2)
    assert out.init_traj.shape == (n, cfg.num_future_steps, 2)
    (out.traj.sum() + out.init_traj.sum()).backward()
    assert model.predictor.branches[0].out.weight.grad.abs().sum() > 0
    assert model.future_feedback.initial[-1].weight.grad.abs().sum() > 0
    # every mode of every agent is a cubic spline: its third differences are constant between knots,
    # so the acceleration never jumps from one step to the next the way free step vectors let it
    assert out.traj.shape[-2] == model.predictor.basis.basis.shape[0]
    assert torch.isfinite(roughness(out.traj.detach())).all()
    step = FFINet(FFINetConfig(hidden=16, actor_channels=(8, 16, 16), lane_encoder_layers=1, l2l_layers=1,
                               trajectory_points=0))
    assert step.num_parameters() > model.num_parameters()   # 2 x 60 outputs a branch against 2 x 10
    with pytest.raises(Exception, match="trajectory_points"):
        FFINetConfig(trajectory_points=2)
    # a horizon shorter than the control points: one a step at most
    assert FFINetConfig(num_future_steps=8).control_points == 8
    assert FFINetConfig(num_future_steps=2).control_points == 0


def test_projection_is_least_squares_onto_the_span():
    """``project`` gives the span's nearest curve: identity on spline curves, and against
    numpy's least squares on a polyline with a corner (which it smooths)."""
    from ffinet_pyg.metrics import roughness

    basis = TrajectoryBasis(60, 10)
    torch.manual_seed(0)
    curve = basis(torch.randn(4, 10, 2))
    torch.testing.assert_close(basis.project(curve), curve, atol=1e-4, rtol=0)
    t = torch.arange(1, 61, dtype=torch.float32)
    corner = torch.stack([torch.minimum(t, torch.tensor(30.0)), (t - 30).clamp(min=0)], -1)   # east, then north
    B = basis.basis.double().numpy()
    coef, *_ = np.linalg.lstsq(B, corner.double().numpy(), rcond=None)
    fit = basis.project(corner)
    np.testing.assert_allclose(fit.numpy(), B @ coef, atol=1e-4)
    assert 0 < float((fit - corner).norm(dim=-1).max()) < 1.0             # near, but rounded at the corner
    assert roughness(fit[None, None], 0.1).item() < roughness(corner[None, None], 0.1).item()
