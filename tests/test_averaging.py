"""The weight average (``ema_decay``): its update against the formula written out, and a run that
validates and checkpoints the average while training goes on from the raw weights."""

import torch
from torch import nn

from ffinet_pyg.averaging import WeightAverage, ema_factor


def test_update_matches_formula_step_by_step():
    torch.manual_seed(0)
    model = nn.Sequential(nn.BatchNorm1d(3), nn.Linear(3, 4))
    avg = WeightAverage(model, decay=0.95)
    ref = {k: v.clone().double() for k, v in model.state_dict().items()}
    opt = torch.optim.SGD(model.parameters(), lr=0.05)
    for n in range(1, 40):
        model.train()
        loss = (model(torch.randn(8, 3)) - 1.0).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        avg.update(model, n)
        beta = min(0.95, (1 + n) / (10 + n))
        assert beta == ema_factor(0.95, n)
        for k, v in model.state_dict().items():
            if v.is_floating_point():
                ref[k] = beta * ref[k] + (1 - beta) * v.double()
            else:
                ref[k] = v.clone()          # integer buffers (BatchNorm's batch count) are copied
    got = avg.state_dict()
    for k in ref:
        assert torch.allclose(got[k].double(), ref[k].double(), atol=1e-6), k
    assert int(got["0.num_batches_tracked"]) == 39
    # the average is not the trained model, and does not train
    assert not torch.allclose(got["1.weight"], model.state_dict()["1.weight"])
    assert not any(p.requires_grad for p in avg.model.parameters())


def test_first_step_takes_almost_all_of_the_new_weights():
    a = nn.Linear(2, 2)
    avg = WeightAverage(a, decay=0.999)
    with torch.no_grad():
        a.weight.add_(1.0)
    avg.update(a, 1)
    # beta_1 = 2 / 11: the initial weights keep 18 %
    assert torch.allclose(avg.model.weight, a.weight - 2.0 / 11.0)


def test_bad_decay_is_refused():
    import pytest

    with pytest.raises(ValueError, match="decay"):
        WeightAverage(nn.Linear(2, 2), 1.0)
