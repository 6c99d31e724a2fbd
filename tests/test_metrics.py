"""The batched torch metrics equal av2's own functions on the same inputs."""

import numpy as np
import pytest
import torch
from av2.datasets.motion_forecasting.eval import metrics as av2m

from ffinet_pyg.metrics import displacement_errors, multi_agent_metrics, single_agent_metrics


def random_case(seed, n=12, k=6, t=60, missing=True):
    g = torch.Generator().manual_seed(seed)
    y = torch.cumsum(torch.randn(n, t, 2, generator=g), 1).double()
    traj = (y[:, None] + torch.randn(n, k, t, 2, generator=g).double().cumsum(2) * 0.3)
    logits = torch.randn(n, k, generator=g).double()
    prob = torch.softmax(logits, -1)
    y_mask = torch.ones(n, t, dtype=torch.bool)
    if missing:   # some agents leave early (a valid prefix), as Argoverse 2 tracks do
        for i, last in zip(range(0, n, 3), (40, 7, 59, 1)):
            y_mask[i, last:] = False
    return traj, prob, y, y_mask


@pytest.mark.parametrize("seed", range(4))
def test_single_agent_metrics_equal_av2(seed):
    traj, prob, y, y_mask = random_case(seed)
    got = single_agent_metrics(traj, prob, y, y_mask)
    for i in range(traj.size(0)):
        n = int(y_mask[i].sum())
        f, gt, p = traj[i, :, :n].numpy(), y[i, :n].numpy(), prob[i].numpy()
        order = np.argsort(-p, kind="stable")
        for k in (1, 6):
            top = order[:k]
            fde = av2m.compute_fde(f[top], gt)
            best = int(np.argmin(fde))
            assert got[f"minFDE_k{k}"][i].item() == pytest.approx(fde[best], abs=1e-9)
            assert got[f"minADE_k{k}"][i].item() == pytest.approx(av2m.compute_ade(f[top], gt)[best], abs=1e-9)
            miss = av2m.compute_is_missed_prediction(f[top], gt, 2.0)[best]
            assert got[f"MR_k{k}"][i].item() == float(miss)
            if k == 6:
                brier = av2m.compute_brier_fde(f[top], gt, p[top])[best]
                assert got["brier_minFDE_k6"][i].item() == pytest.approx(brier, abs=1e-9)


def test_missing_steps_use_the_truncated_track():
    traj, prob, y, y_mask = random_case(9)
    ade, fde = displacement_errors(traj, y, y_mask)
    for i in range(traj.size(0)):
        n = int(y_mask[i].sum())
        np.testing.assert_allclose(ade[i].numpy(), av2m.compute_ade(traj[i, :, :n].numpy(), y[i, :n].numpy()))
        np.testing.assert_allclose(fde[i].numpy(), av2m.compute_fde(traj[i, :, :n].numpy(), y[i, :n].numpy()))


@pytest.mark.parametrize("seed", range(3))
def test_multi_agent_metrics_equal_av2_world_functions(seed):
    traj, prob, y, y_mask = random_case(seed, n=14, missing=False)
    # make some agents pass close to each other so collisions happen
    traj[3] = traj[4] + 0.3
    batch = torch.tensor([0] * 6 + [1] * 5 + [2] * 3)
    got = multi_agent_metrics(traj, prob, y, y_mask, batch, 3)
    for b in range(3):
        idx = (batch == b).nonzero().view(-1)
        f, gt = traj[idx].numpy(), y[idx].numpy()
        world_prob = prob[idx].numpy().mean(0)
        world_prob = world_prob / world_prob.sum()
        wfde = av2m.compute_world_fde(f, gt)
        best = int(np.argmin(wfde))
        assert got["avgMinFDE"][b].item() == pytest.approx(wfde[best], abs=1e-9)
        assert got["avgMinADE"][b].item() == pytest.approx(av2m.compute_world_ade(f, gt)[best], abs=1e-9)
        assert got["actorMR"][b].item() == pytest.approx(av2m.compute_world_misses(f, gt, 2.0)[:, best].mean())
        assert got["actorCR"][b].item() == pytest.approx(av2m.compute_world_collisions(f, 1.0)[:, best].mean())
        brier = av2m.compute_world_brier_fde(f, gt, world_prob)[best]
        assert got["avgBrierMinFDE"][b].item() == pytest.approx(brier, abs=1e-9)
    assert got["actorCR"][0].item() > 0   # the planted collision is seen


def test_group_breakdown_against_a_loop():
    """Per-group metrics, top-1 accuracy and the max-margin pair share, agent by agent."""
    from types import SimpleNamespace

    from ffinet_pyg.data.av2_reader import FOCAL_TRACK, OBJECT_TYPES, SCORED_TRACK
    from ffinet_pyg.metrics import GroupBreakdown

    g = torch.Generator().manual_seed(3)
    n, k, tp = 40, 6, 12
    y = torch.cumsum(torch.randn(n, tp, 2, generator=g) * torch.rand(n, 1, 1, generator=g) * 2, 1)
    y_mask = torch.rand(n, tp, generator=g) > 0.1
    y_mask[5] = False                                      # no future: in no group
    traj = y[:, None] + torch.randn(n, k, tp, 2, generator=g) * 2
    prob = torch.softmax(torch.randn(n, k, generator=g), -1)
    category = torch.randint(0, 4, (n,), generator=g)
    object_type = torch.randint(0, 3, (n,), generator=g)
    loss_mask = torch.rand(n, generator=g) > 0.3
    data = {"agent": SimpleNamespace(y=y, y_mask=y_mask, category=category, object_type=object_type,
                                     loss_mask=loss_mask)}
    bd = GroupBreakdown(cls_threshold=2.0, cls_ignore=0.2)
    bd.update(traj[:25], prob[:25], {"agent": SimpleNamespace(**{key: v[:25] for key, v in vars(data["agent"]).items()})})
    bd.update(traj[25:], prob[25:], {"agent": SimpleNamespace(**{key: v[25:] for key, v in vars(data["agent"]).items()})})
    got = bd.compute()

    rows, pairs = [], {"stopped": 0, "moving": 0}
    for i in range(n):
        valid = y_mask[i].nonzero().view(-1)
        if len(valid) == 0:
            continue
        last = int(valid.max())
        fde = (traj[i, :, last] - y[i, last]).norm(dim=-1)
        top = int(prob[i].argmax())
        stopped = float(y[i, last].norm()) < 2.0
        groups = {"all", "moving" if not stopped else "stopped", f"type:{OBJECT_TYPES[int(object_type[i])]}",
                  {FOCAL_TRACK: "focal", SCORED_TRACK: "scored"}.get(int(category[i]), "other")}
        rows.append((groups, float(fde.min()), float(fde[top]), float(top == int(fde.argmin()))))
        if loss_mask[i] and fde.min() < 2.0:
            pairs["stopped" if stopped else "moving"] += int((fde - fde.min() > 0.2).sum())
    for name in ("all", "focal", "scored", "other", "moving", "stopped", "type:vehicle"):
        sel = [r for r in rows if name in r[0]]
        assert got[name]["agents"] == len(sel), name
        assert abs(got[name]["minFDE_k6"] - np.mean([r[1] for r in sel])) < 1e-5, name
        assert abs(got[name]["minFDE_k1"] - np.mean([r[2] for r in sel])) < 1e-5, name
        assert abs(got[name]["top1"] - np.mean([r[3] for r in sel])) < 1e-6, name
    total = pairs["stopped"] + pairs["moving"]
    assert got["cls_pairs"]["pairs"] == total
    assert abs(got["cls_pairs"]["stopped_share"] - pairs["stopped"] / total) < 1e-9
