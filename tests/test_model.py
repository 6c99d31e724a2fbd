"""The whole FFINet model: shapes, gradients, invariance, batching, ablations, fitting."""

import dataclasses

import numpy as np
import pytest
import torch
from torch_geometric.loader import DataLoader

from ffinet_pyg import FFINet, FFINetConfig, FFINetLoss
from ffinet_pyg.config import ConfigError
from ffinet_pyg.data import build_scene_graph, decompose, process_scene, read_map, read_scenario
from ffinet_pyg.data.decompose import restore_agent_future
from helpers import transform_scene

CFG = FFINetConfig()
SMALL = FFINetConfig(hidden=32)          # same architecture, narrower: fast on CPU

ABLATIONS = {
    "full": {},
    "cur_none": dict(current_fusion="none"),
    "cur_neighbors": dict(current_fusion="neighbors"),
    "no_current_positions": dict(use_current_positions=False),
    "no_relative": dict(use_relative=False),
    "feedback_only": dict(use_future_interaction=False, use_feedforward=False),
    "feedback_future": dict(use_feedforward=False),
    "no_future_feedback": dict(use_feedback=False, use_future_interaction=False, use_feedforward=False),
    "no_global": dict(use_global_fusion=False),
    "baseline": dict(current_fusion="none", use_feedback=False, use_future_interaction=False,
                     use_feedforward=False, use_global_fusion=False),
}


def batch_of(graphs):
    return next(iter(DataLoader(graphs, batch_size=len(graphs))))


@pytest.fixture(scope="module")
def real_graph(sample_dir):
    return process_scene(sample_dir, CFG)


@pytest.fixture(scope="module")
def synthetic_graphs(tmp_path_factory):
    from ffinet_pyg.data.synthetic import write_synthetic_scenario

    root = tmp_path_factory.mktemp("syn")
    return [process_scene(write_synthetic_scenario(root, f"s{i}", seed=i, num_agents=10, num_roads=2,
                                                   segments_per_lane=4), CFG) for i in range(3)]


@pytest.mark.parametrize("name", list(ABLATIONS))
def test_outputs_and_gradients_reach_every_parameter(name, synthetic_graphs):
    torch.manual_seed(0)
    cfg = dataclasses.replace(SMALL, **ABLATIONS[name])
    model = FFINet(cfg)
    batch = batch_of(synthetic_graphs)
    out = model(batch)
    n = batch["agent"].num_nodes
    assert out.traj.shape == (n, cfg.num_modes, cfg.num_future_steps, 2)
    assert out.logits.shape == (n, cfg.num_modes)
    assert (out.init_traj is None) == (not cfg.use_future_feedback)
    assert torch.isfinite(out.traj).all() and torch.isfinite(out.logits).all()
    torch.testing.assert_close(out.prob.sum(-1), torch.ones(n))
    losses = FFINetLoss(cfg)(out, batch)
    assert torch.isfinite(losses["total"]) and losses["num_agents"] > 0
    # every parameter is connected to the outputs (WTA alone leaves losing modes untouched)
    total = out.traj.sum() + out.logits.sum() + (out.init_traj.sum() if out.init_traj is not None else 0)
    total.backward()
    dead = [k for k, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not dead, dead


def test_real_scene_forward_and_loss_terms(real_graph):
    torch.manual_seed(0)
    model = FFINet(CFG)
    batch = batch_of([real_graph])
    out = model(batch)
    assert out.traj.shape == (real_graph["agent"].num_nodes, 6, 60, 2)
    losses = FFINetLoss(CFG)(out, batch)
    assert set(losses) >= {"total", "reg", "end", "cls", "init"}
    expected = losses["reg"] + 0.5 * losses["end"] + 2.0 * losses["cls"] + 0.2 * losses["init"]
    torch.testing.assert_close(losses["total"], expected)
    assert losses["num_agents"] == int(real_graph["agent"].loss_mask.sum())


def test_loss_against_explicit_computation():
    """WTA regression, endpoint, max-margin and initial terms, computed by hand per agent."""
    from types import SimpleNamespace

    from ffinet_pyg.model import FFINetOutput

    g = torch.Generator().manual_seed(0)
    n, k, tp = 5, 3, 8
    y = torch.randn(n, tp, 2, generator=g)
    y_mask = torch.ones(n, tp, dtype=torch.bool)
    y_mask[1, 5:] = False
    y_mask[3] = False                         # nothing to supervise
    loss_mask = torch.tensor([True, True, False, True, True])
    traj = y[:, None] + torch.randn(n, k, tp, 2, generator=g) * torch.tensor([0.3, 1.0, 3.0]).view(1, k, 1, 1)
    logits, init = torch.randn(n, k, generator=g), y + torch.randn(n, tp, 2, generator=g)
    cfg = FFINetConfig(num_modes=k, num_future_steps=tp, cls_loss="max_margin")
    data = {"agent": SimpleNamespace(y=y, y_mask=y_mask, loss_mask=loss_mask)}
    got = FFINetLoss(cfg)(FFINetOutput(traj, logits, init), data)

    def sl1(a, b):
        d = (a - b).abs()
        return torch.where(d < 1, 0.5 * d ** 2, d - 0.5).sum()
    reg = end = ini = steps = 0.0
    hinges = []
    agents = [0, 1, 4]
    for i in agents:
        valid = y_mask[i].nonzero().view(-1)
        last = int(valid.max())
        dist = (traj[i, :, last] - y[i, last]).norm(dim=-1)
        b = int(dist.argmin())
        reg += sl1(traj[i, b, valid], y[i, valid])
        ini += sl1(init[i, valid], y[i, valid])
        steps += len(valid)
        end += sl1(traj[i, b, last], y[i, last])
        if dist[b] < 2.0:
            for j in range(k):
                if dist[j] - dist[b] > 0.2 and logits[i, b] - logits[i, j] < 0.2:
                    hinges.append(0.2 - (logits[i, b] - logits[i, j]))
    torch.testing.assert_close(got["reg"], reg / steps)
    torch.testing.assert_close(got["init"], ini / steps)
    torch.testing.assert_close(got["end"], end / len(agents))
    torch.testing.assert_close(got["cls"], torch.stack(hinges).mean() if hinges else torch.tensor(0.0))
    assert got["num_agents"] == 3

    # cross-entropy score loss: -log softmax(s_i)[k*], one term per loss agent
    ce = FFINetLoss(dataclasses.replace(cfg, cls_loss="cross_entropy"))(FFINetOutput(traj, logits, init), data)
    want = []
    for i in agents:
        last = int(y_mask[i].nonzero().max())
        b = int((traj[i, :, last] - y[i, last]).norm(dim=-1).argmin())
        want.append(-torch.log_softmax(logits[i], -1)[b])
    torch.testing.assert_close(ce["cls"], torch.stack(want).mean())
    soft = FFINetLoss(dataclasses.replace(cfg, cls_loss="soft_cross_entropy", cls_temperature=1.5))(
        FFINetOutput(traj, logits, init), data)
    want = []
    for i in agents:
        last = int(y_mask[i].nonzero().max())
        t = torch.softmax(-(traj[i, :, last] - y[i, last]).norm(dim=-1) / 1.5, -1)
        want.append(-(t * torch.log_softmax(logits[i], -1)).sum())
    torch.testing.assert_close(soft["cls"], torch.stack(want).mean())
    torch.testing.assert_close(ce["reg"], got["reg"])

    # joint winner-takes-all: agents 0, 1 in scene 0 and agent 4 in scene 1 share one mode per scene
    batch = torch.tensor([0, 0, 0, 1, 1])
    data_b = {"agent": SimpleNamespace(y=y, y_mask=y_mask, loss_mask=loss_mask, batch=batch)}
    jcfg = dataclasses.replace(cfg, joint_weight=0.7)
    joint = FFINetLoss(jcfg)(FFINetOutput(traj, logits, init), data_b)
    total = 0.0
    for members in ([0, 1], [4]):
        err = torch.zeros(k)
        for i in members:
            last = int(y_mask[i].nonzero().max())
            err += (traj[i, :, last] - y[i, last]).norm(dim=-1)
        w = int(err.argmin())
        for i in members:
            valid = y_mask[i].nonzero().view(-1)
            total += sl1(traj[i, w, valid], y[i, valid])
    torch.testing.assert_close(joint["joint"], total / steps)
    torch.testing.assert_close(joint["total"], got["total"] + 0.7 * joint["joint"])

    # reg_beta: every regression term's smooth-L1 turns linear at beta m (the paper's: 1)
    beta = 0.1
    small = FFINetLoss(dataclasses.replace(cfg, reg_beta=beta))(FFINetOutput(traj, logits, init), data)

    def sl1b(a, b):
        d = (a - b).abs()
        return torch.where(d < beta, 0.5 * d ** 2 / beta, d - 0.5 * beta).sum()
    reg = end = ini = 0.0
    for i in agents:
        valid = y_mask[i].nonzero().view(-1)
        last = int(valid.max())
        b = int((traj[i, :, last] - y[i, last]).norm(dim=-1).argmin())
        reg += sl1b(traj[i, b, valid], y[i, valid])
        ini += sl1b(init[i, valid], y[i, valid])
        end += sl1b(traj[i, b, last], y[i, last])
    torch.testing.assert_close(small["reg"], reg / steps)
    torch.testing.assert_close(small["init"], ini / steps)
    torch.testing.assert_close(small["end"], end / len(agents))
    torch.testing.assert_close(small["cls"], got["cls"])


@pytest.mark.parametrize("angle,shift", [(1.1, (300.0, -50.0)), (-2.5, (-2500.0, 1800.0))])
def test_predictions_invariant_to_rotating_and_translating_the_scene(sample_files, angle, shift):
    torch.manual_seed(0)
    model = FFINet(SMALL).eval()
    scen, lanes = read_scenario(sample_files[0]), read_map(sample_files[1])
    g1 = batch_of([build_scene_graph(decompose(scen, lanes, SMALL), SMALL)])
    g2 = batch_of([build_scene_graph(decompose(*transform_scene(scen, lanes, angle, shift), SMALL), SMALL)])
    with torch.no_grad():
        o1, o2 = model(g1), model(g2)
    torch.testing.assert_close(o1.traj, o2.traj, atol=1e-4, rtol=0)
    torch.testing.assert_close(o1.logits, o2.logits, atol=1e-4, rtol=0)
    # mapped back to the city, they move with the scene
    c1, c2 = o1.to_city(g1).numpy(), o2.to_city(g2).numpy()
    c, s = np.cos(angle), np.sin(angle)
    moved = c1 @ np.array([[c, s], [-s, c]]) + np.asarray(shift)
    np.testing.assert_allclose(c2, moved, atol=1e-3)


def test_to_city_matches_restored_ground_truth(real_graph):
    """Feeding the ground truth through to_city gives av2's own future positions."""
    from ffinet_pyg.model import FFINetOutput

    batch = batch_of([real_graph])
    a = batch["agent"]
    out = FFINetOutput(a.y[:, None].repeat(1, 6, 1, 1), torch.zeros(a.num_nodes, 6), None)
    city = out.to_city(batch)[:, 0].numpy()
    ref = restore_agent_future(a.y.numpy(), a.pos.numpy(), a.heading.numpy(), batch.origin[0].numpy(),
                               float(batch.theta[0]))
    np.testing.assert_allclose(city, ref, atol=1e-4)


def test_batch_gives_each_scene_its_own_predictions(real_graph, synthetic_graphs):
    torch.manual_seed(0)
    model = FFINet(SMALL).eval()
    scenes = [real_graph, synthetic_graphs[0]]
    with torch.no_grad():
        joint = model(batch_of(scenes))
        alone = [model(batch_of([s])) for s in scenes]
    n0 = scenes[0]["agent"].num_nodes
    torch.testing.assert_close(joint.traj[:n0], alone[0].traj, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(joint.traj[n0:], alone[1].traj, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(joint.logits[n0:], alone[1].logits, atol=1e-4, rtol=1e-4)


def _count(module):
    return sum(p.numel() for p in module.parameters())


def test_each_ablation_switch_removes_exactly_its_module():
    full = FFINet(CFG)
    n_full = full.num_parameters()
    ri = _count(full.future_feedback.feedback)       # one relative interaction block
    ff = full.future_feedback
    expected = {
        "no_global": n_full - _count(full.global_fusion),
        "cur_none": n_full - _count(full.current_fusion),
        "cur_neighbors": n_full,
        "no_current_positions": n_full - _count(full.current_fusion) - _count(full.agent_position_encoder)
        - _count(full.lane_position_encoder),
        "feedback_future": n_full - ri,
        "feedback_only": n_full - 2 * ri,
        # and the score head's offsets from the initial prediction (2 inputs of MLP^4's first layer)
        "no_future_feedback": n_full - _count(ff) - 2 * CFG.hidden,
    }
    for name, n in expected.items():
        got = FFINet(dataclasses.replace(CFG, **ABLATIONS[name])).num_parameters()
        assert got == n, name
    # relative information: each of the 9 blocks loses its two edge MLP^2 and the edge slice of W,
    # and each of the 9 LaneGCN layers (1 encoder, 4 L2L, 4 global L2L) its lane-edge weights
    h = CFG.hidden
    per_block = _count(ff.feedback.pos_mlp) + _count(ff.feedback.angle_mlp) + h * h
    per_lane_layer = CFG.num_lane_relations * 4 * h
    assert FFINet(dataclasses.replace(CFG, use_relative=False)).num_parameters() == (
        n_full - 9 * per_block - 9 * per_lane_layer)
    assert FFINet(dataclasses.replace(CFG, lane_relative=False)).num_parameters() == n_full - 9 * per_lane_layer
    assert FFINet(dataclasses.replace(CFG, use_object_type=False)).num_parameters() == n_full - 10 * h
    # the scales and residuals change the function, not the parameters
    assert FFINet(dataclasses.replace(CFG, interaction_residual=False, position_scale=1.0, rel_pos_scale=1.0,
                                      endpoint_scale=1.0)).num_parameters() == n_full
    assert not hasattr(FFINet(dataclasses.replace(CFG, use_global_fusion=False)), "global_fusion")


def test_table_x_parameter_counts_within_15_percent():
    paper = {(False, False, False): 2.874, (False, True, True): 5.701, (True, False, True): 4.873,
             (True, True, False): 4.699, (True, True, True): 6.200}
    for (cur, fut, glob), ref in paper.items():
        cfg = FFINetConfig(num_hist_steps=20, num_future_steps=30, current_fusion="nearest" if cur else "none",
                           use_feedback=fut, use_future_interaction=fut, use_feedforward=fut,
                           use_global_fusion=glob)
        n = FFINet(cfg).num_parameters() / 1e6
        assert abs(n / ref - 1) <= 0.15, (cur, fut, glob, n, ref)


@pytest.mark.slow
def test_model_fits_one_small_scene(synthetic_graphs):
    torch.manual_seed(0)
    cfg = dataclasses.replace(SMALL, actor_channels=(16, 32, 32))   # the main job's CPU widths
    model = FFINet(cfg)
    loss_fn = FFINetLoss(cfg)
    batch = batch_of(synthetic_graphs[:1])
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)     # the paper's learning rate
    losses = []
    for step in range(150):
        opt.zero_grad()
        loss = loss_fn(model(batch), batch)["total"]
        loss.backward()
        opt.step()
        losses.append(loss.item())
    # 150 steps, judged on the last ten: where the loss is at step 100 swings 2x with float rounding
    # (1.27 or 2.17 from 13.9 for two anchors equal to 4e-6 m), by step 150 it is 0.2-0.4
    assert min(losses[-10:]) < losses[0] / 10, (losses[0], losses[-10:])


def test_min_risk_ranking_against_brute_force():
    """The mode ranked first has the least expected endpoint distance to the mixture (a loop over
    agents and mode pairs); each agent keeps its own set of probabilities and its trajectories."""
    from ffinet_pyg.modules.predictor import rank_min_risk

    g = torch.Generator().manual_seed(0)
    traj = torch.randn(40, 6, 5, 2, generator=g).cumsum(2) * 5
    logits = torch.randn(40, 6, generator=g) * 2
    ranked = rank_min_risk(traj, logits)
    prob = torch.softmax(logits, -1)
    for i in range(40):
        risk = [sum(float(prob[i, j]) * float((traj[i, k, -1] - traj[i, j, -1]).norm()) for j in range(6))
                for k in range(6)]
        best, top = int(np.argmin(risk)), int(logits[i].argmax())
        assert int(ranked[i].argmax()) == best
        expected = logits[i].clone()
        expected[best], expected[top] = logits[i, top], logits[i, best]
        torch.testing.assert_close(ranked[i], expected)


def test_forward_never_ranks_decode_does(real_graph):
    """``forward`` gives the predictor's own scores in training and in eval mode alike (so a loss in
    eval mode sees what training sees); :meth:`FFINet.decode` ranks them by ``mode_ranking``."""
    from ffinet_pyg.model import decode
    from ffinet_pyg.modules.predictor import rank_min_risk

    torch.manual_seed(0)
    model = FFINet(SMALL)
    batch = batch_of([real_graph])
    with torch.no_grad():
        train_out = model(batch)
        model.eval()
        eval_out = model(batch)
    # the same function in both modes (LayerNorm only: no dropout, no batch statistics)
    torch.testing.assert_close(eval_out.logits, train_out.logits)
    torch.testing.assert_close(eval_out.traj, train_out.traj)
    ranked = model.decode(eval_out)
    torch.testing.assert_close(ranked.logits, rank_min_risk(eval_out.traj, eval_out.logits))
    assert not torch.equal(ranked.logits, eval_out.logits)      # min-risk swapped some scores
    torch.testing.assert_close(ranked.traj, eval_out.traj)
    model.config = dataclasses.replace(SMALL, mode_ranking="probability")
    assert model.decode(eval_out) is eval_out
    assert decode(torch.nn.Identity(), eval_out) is eval_out   # a model without a decode step
    loss_eval = FFINetLoss(SMALL)(eval_out, batch)["total"]
    loss_train = FFINetLoss(SMALL)(train_out, batch)["total"]
    torch.testing.assert_close(loss_eval, loss_train)
    assert FFINetConfig.paper_faithful().mode_ranking == "probability"


@pytest.mark.parametrize("parts", [(True, True, True), (True, False, False), (True, True, False)])
def test_future_feedback_counts_o_once(real_graph, parts):
    """Blocks whose interaction terms are zero leave ``f_i = o_i``: with residual blocks (which carry
    ``o_i`` through the chain) as without (``f_i = o_i + f^f_i``, the paper's form), never ``2 o_i``."""
    from ffinet_pyg.modules.future_feedback import FutureFeedback

    torch.manual_seed(0)
    batch = batch_of([real_graph])
    n, h = batch["agent"].num_nodes, 16
    e_v, o = torch.randn(n, h), torch.randn(n, h)
    for residual in (True, False):
        ff = FutureFeedback(h, 60, *parts, residual=residual, actor_channels=(8, 8, 8))
        blocks = [b for b in (ff.feedback, ff.future, ff.feedforward) if b is not None]
        with torch.no_grad():
            for b in blocks:                 # each block's interaction term I(...) = 0
                b.update_mlp.lin2.weight.zero_()
                b.update_mlp.lin2.bias.zero_()
            f, _ = ff(e_v, o, batch)
        torch.testing.assert_close(f, o)   # I = 0: f_i = o_i (+ 0), once, with or without residuals


def test_actor_channels_set_both_trajectory_encoders():
    """``actor_channels`` sizes the 1D CNN pyramid of the history and the future encoder alike;
    the default is LaneGCN's ActorNet (32, 64, 128) at any hidden size."""
    def widths(enc):
        return ([g[0].conv1.conv.out_channels for g in enc.groups],
                [lat.conv.in_channels for lat in enc.lateral], enc.output.conv1.conv.out_channels)

    model = FFINet(FFINetConfig(hidden=32, actor_channels=(16, 32, 32)))
    for enc in (model.trajectory_encoder, model.future_feedback.future_encoder):
        assert widths(enc) == ([16, 32, 32], [16, 32, 32], 32)
    assert widths(FFINet(FFINetConfig(hidden=32)).trajectory_encoder) == ([32, 64, 128], [32, 64, 128], 32)



def _actornet_reference(enc, seq):
    """LaneGCN's ActorNet written plainly on [N, C, L] tensors (conv1d, group_norm, linear
    interpolation), with the parameters of ``enc``: what the channels-last encoder must compute."""
    import torch.nn.functional as F

    def block(b, x):
        y = F.conv1d(x, b.conv.weight, stride=b.conv.stride, padding=b.conv.padding)
        y = F.group_norm(y, 1, b.norm.weight, b.norm.bias, b.norm.eps)
        return torch.relu(y) if b.act else y

    def res(r, x):
        skip = x if r.down is None else block(r.down, x)
        return torch.relu(block(r.conv2, block(r.conv1, x)) + skip)

    x, levels = seq.transpose(1, 2), []
    for group in enc.groups:
        for r in group:
            x = res(r, x)
        levels.append(x)
    out = block(enc.lateral[-1], levels[-1])
    for i in range(len(levels) - 2, -1, -1):
        out = F.interpolate(out, size=levels[i].size(-1), mode="linear", align_corners=False)
        out = out + block(enc.lateral[i], levels[i])
    return enc.temporal(res(enc.output, out).flatten(1))


@pytest.mark.parametrize("steps,channels,batch", [(49, (32, 64, 128), 9), (60, (16, 32, 32), 9), (7, (8, 8), 9),
                                                   (60, (8, 16, 16), 25)])
def test_trajectory_encoder_equals_the_plain_1d_actornet(steps, channels, batch):
    """The channels-last ``conv2d`` form of the trajectory encoder is LaneGCN's 1D ActorNet:
    same outputs and same gradients for every parameter and the input, odd lengths included.
    (60, (8, 16, 16), 25): where torch's own strided 1x1 channels-last conv aborted the process in
    its backward (2 threads, AVX-512 AMD EPYC; ``Conv1dBlock.forward``)."""
    from ffinet_pyg.modules.encoders import TrajectoryEncoder

    torch.manual_seed(0)
    enc = TrajectoryEncoder(3, steps, 32, channels)
    seq = torch.randn(batch, steps, 3)
    a, b = seq.clone().requires_grad_(), seq.clone().requires_grad_()
    got, want = enc(a), _actornet_reference(enc, b)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
    g = torch.randn_like(got)
    grads = torch.autograd.grad(got, [a, *enc.parameters()], g)
    ref = torch.autograd.grad(want, [b, *enc.parameters()], g)
    for x, y in zip(grads, ref):
        torch.testing.assert_close(x, y, atol=1e-4, rtol=1e-4)


def test_every_norm_normalizes_the_last_dimension_and_the_model_trains_with_it(synthetic_root):
    """``norm`` = group / batch on ``[..., C]`` features of any rank equal torch's norm on the rows
    ``[M, C]`` (the score head's ``[N, K, C]`` once made BatchNorm1d take the K modes for channels
    and the model fail), keep the norm's own parameter names (checkpoints load), and a whole model
    runs forward and backward with each norm."""
    from torch import nn

    from ffinet_pyg.nn.mlp import make_norm

    torch.manual_seed(0)
    x = torch.randn(5, 6, 8)
    for name, ref in (("group", nn.GroupNorm(1, 8)), ("batch", nn.BatchNorm1d(8)), ("layer", nn.LayerNorm(8))):
        norm = make_norm(name, 8)
        assert set(norm.state_dict()) == set(ref.state_dict()), name
        norm.load_state_dict(ref.state_dict())
        torch.testing.assert_close(norm(x), ref(x.reshape(-1, 8)).view(5, 6, 8))
        torch.testing.assert_close(norm(x[:, 0]), ref(x[:, 0]))
    graphs = [process_scene(p, CFG) for p in sorted((synthetic_root / "train").iterdir())[:2]]
    for name in ("group", "batch"):
        cfg = dataclasses.replace(CFG, hidden=16, actor_channels=(8, 16, 16), norm=name)
        model = FFINet(cfg)
        batch = batch_of(graphs)
        loss = FFINetLoss(cfg)(model(batch), batch)["total"]
        loss.backward()
        assert torch.isfinite(loss) and all(p.grad is not None for p in model.predictor.score.parameters())
        model.eval()
        with torch.no_grad():
            assert torch.isfinite(model(batch).traj).all()


def test_score_mode_embedding_starts_as_the_shared_head_and_tells_modes_apart():
    """m_k is zero at the start (the paper's scores exactly); set, it moves mode k's score by the
    score MLP of [MLP^4(endpoint) + m_k, g], computed here by hand."""
    from ffinet_pyg.modules.predictor import MultiModalPredictor

    torch.manual_seed(0)
    plain = MultiModalPredictor(16, 4, 30, trajectory_points=6)
    with_m = MultiModalPredictor(16, 4, 30, trajectory_points=6, mode_embedding=True)
    missing, unexpected = with_m.load_state_dict(plain.state_dict(), strict=False)
    assert missing == ["mode_embedding"] and not unexpected
    g = torch.randn(5, 16)
    anchor = torch.randn(5, 4, 30, 2).cumsum(2)
    t0, s0 = plain(g, anchor)
    t1, s1 = with_m(g, anchor)
    assert torch.equal(t0, t1) and torch.equal(s0, s1)
    with torch.no_grad():
        with_m.mode_embedding.copy_(torch.randn(4, 16))
    t2, s2 = with_m(g, anchor)
    assert torch.equal(t0, t2)                                  # the trajectories do not see m_k
    end = plain.endpoint(t0[:, :, -1] / plain.endpoint_scale) + with_m.mode_embedding
    ref = plain.score(torch.cat([end, g[:, None].expand(-1, 4, -1)], -1)).squeeze(-1)
    assert torch.allclose(s2, ref, atol=1e-6) and not torch.allclose(s2, s0)
    # the flag reaches the model from the config, and a model without it has no such parameter
    names = {n for n, _ in FFINet(FFINetConfig(hidden=16, score_mode_embedding=True)).named_parameters()}
    assert "predictor.mode_embedding" in names
    assert not any("mode_embedding" in n for n, _ in FFINet(FFINetConfig(hidden=16)).named_parameters())


def test_score_steps_let_the_score_head_read_a_mode_before_its_end():
    """With score_steps the score is the MLPs of [p^T, p^s1, ...] / scale and g (by hand), so two modes
    that end at one point but differ at step s1 score apart; without, only the endpoint counts."""
    from ffinet_pyg.modules.predictor import MultiModalPredictor

    torch.manual_seed(0)
    plain = MultiModalPredictor(16, 4, 30, trajectory_points=6)
    shaped = MultiModalPredictor(16, 4, 30, trajectory_points=6, score_steps=(10, 20))
    assert shaped.endpoint[0].in_features == 6 and plain.endpoint[0].in_features == 2
    g = torch.randn(5, 16)
    anchor = torch.randn(5, 4, 30, 2).cumsum(2)
    bent = anchor.clone()
    bent[:, :, 9] += 3.0                                   # step 10 only: same endpoints
    for head, moves in ((plain, False), (shaped, True)):
        t0, s0 = head(g, anchor)
        t1, s1 = head(g, bent)
        assert torch.equal(t0[:, :, -1], t1[:, :, -1])
        assert torch.allclose(s0, s1) != moves
    traj, score = shaped(g, anchor)
    points = torch.cat([traj[:, :, 29], traj[:, :, 9], traj[:, :, 19]], -1) / shaped.endpoint_scale
    ref = shaped.score(torch.cat([shaped.endpoint(points), g[:, None].expand(-1, 4, -1)], -1)).squeeze(-1)
    assert torch.allclose(score, ref, atol=1e-6)
    # from the config (score_steps is off by default; the offsets from the initial prediction are on)
    assert FFINet(FFINetConfig(hidden=16, score_steps=(10, 30), score_init_offset=False)).predictor.endpoint[0].in_features == 6
    assert FFINet(FFINetConfig(hidden=16, score_steps=(10, 30))).predictor.endpoint[0].in_features == 12   # + offsets
    assert FFINetConfig().score_steps == ()
    with pytest.raises(ValueError, match="score_steps"):
        FFINetConfig(score_steps=(60,))


def test_dropout_acts_in_training_only_and_leaves_the_weights_as_they_are(synthetic_graphs):
    cfg = dataclasses.replace(CFG, dropout=0.3)
    torch.manual_seed(0)
    net = FFINet(cfg)
    torch.manual_seed(0)
    plain = FFINet(dataclasses.replace(cfg, dropout=0.0))
    assert isinstance(plain.dropout, torch.nn.Identity)        # off: the stages meet as before
    state = net.state_dict()
    assert state.keys() == plain.state_dict().keys()
    assert all(torch.equal(v, plain.state_dict()[k]) for k, v in state.items())
    batch = batch_of(synthetic_graphs)
    net.eval(), plain.eval()
    with torch.no_grad():
        assert torch.equal(net(batch).traj, plain(batch).traj)
        net.train()
        a, b = net(batch), net(batch)
    assert not torch.equal(a.traj, b.traj) and torch.isfinite(a.traj).all()
    with pytest.raises(ConfigError, match="dropout"):
        FFINetConfig(dropout=1.0)


def test_score_init_offset_reads_each_mode_against_the_initial_prediction(synthetic_graphs):
    """With init_offset the score is the MLPs of [p^T, p^T - p^c_T] / scale and g (by hand): moving the
    initial prediction alone moves the scores, and no score gradient reaches it; in the full model
    the option needs future feedback and trains end to end."""
    from ffinet_pyg.modules.predictor import MultiModalPredictor

    torch.manual_seed(0)
    head = MultiModalPredictor(16, 4, 30, trajectory_points=6, init_offset=True)
    assert head.endpoint[0].in_features == 4
    g = torch.randn(5, 16)
    anchor = torch.randn(5, 4, 30, 2).cumsum(2)
    init = torch.randn(5, 30, 2, requires_grad=True)
    traj, score = head(g, anchor, init)
    end = traj[:, :, 29]
    points = torch.cat([end, end - init[:, None, 29]], -1) / head.endpoint_scale
    ref = head.score(torch.cat([head.endpoint(points), g[:, None].expand(-1, 4, -1)], -1)).squeeze(-1)
    assert torch.allclose(score, ref, atol=1e-6)
    moved = init.detach().clone()
    moved[:, 29] += 5.0
    t2, s2 = head(g, anchor, moved)
    assert torch.equal(t2, traj) and not torch.allclose(s2, score)
    score.sum().backward()
    assert init.grad is None                                    # detached, as the endpoint is
    with pytest.raises(ValueError, match="initial prediction"):
        head(g, anchor)
    # from the config: on by default where future feedback makes an initial prediction; without
    # one (Table V's baseline) and in the paper's reading the head reads the modes alone
    assert FFINetConfig().score_reads_init and not FFINetConfig.paper_faithful().score_reads_init
    no_ff = FFINetConfig(hidden=32, use_feedback=False, use_future_interaction=False, use_feedforward=False)
    assert no_ff.score_init_offset and not no_ff.score_reads_init
    assert FFINet(no_ff).predictor.endpoint[0].in_features == 2
    net = FFINet(dataclasses.replace(SMALL, score_init_offset=True))
    assert net.predictor.endpoint[0].in_features == 4
    out = net(batch_of(synthetic_graphs))
    out.logits.sum().backward()
    assert torch.isfinite(out.logits).all()
    assert net.predictor.endpoint[0].weight.grad is not None
