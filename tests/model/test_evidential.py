"""Dirichlet outputs, decision, losses and the w schedule against independent values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.distributions import Dirichlet, kl_divergence

from model.evidential import decide, dirichlet, dirichlet_np, zero_evidence_share
from model.losses import (
    evidential_loss,
    geometric_loss,
    kl_dirichlet_uniform,
    total_loss,
    w_schedule,
)
from model.network import EgoLaneOutput


def test_dirichlet__hand_computed():
    alpha, p, u = dirichlet(torch.tensor([[[2.0, 0.0, 1.0], [0.0, 0.0, 0.0]]]))
    assert torch.allclose(alpha, torch.tensor([[[3.0, 1.0, 2.0], [1.0, 1.0, 1.0]]]))
    assert torch.allclose(p[0, 0], torch.tensor([0.5, 1 / 6, 1 / 3]))
    assert torch.allclose(u, torch.tensor([[0.5, 1.0]]))


def test_dirichlet__invariants_and_numpy_twin():
    e = torch.rand(5, 2, 3) * 10
    alpha, p, u = dirichlet(e)
    assert bool((alpha >= 1).all())
    assert torch.allclose(p.sum(-1), torch.ones(5, 2))
    assert bool(((u > 0) & (u <= 1)).all())
    _, p2, u2 = dirichlet_np(e.numpy())
    np.testing.assert_allclose(p2, p.numpy(), atol=1e-6)
    np.testing.assert_allclose(u2, u.numpy(), atol=1e-6)


def test_decide__lower_uncertainty_head_and_threshold():
    probs = torch.tensor([[[0.2, 0.7, 0.1], [0.6, 0.3, 0.1]], [[0.5, 0.3, 0.2], [0.1, 0.1, 0.8]]])
    unc = torch.tensor([[0.3, 0.6], [0.9, 0.7]])
    d = decide(probs, unc, threshold=0.5)
    assert d.head.tolist() == [0, 1]
    assert d.index.tolist() == [1, 2]
    assert d.accepted.tolist() == [True, False]
    assert decide(probs, unc, threshold=1.0).accepted.tolist() == [True, True]


def test_decide__ties_go_left_and_to_lower_index():
    probs = np.array([[[0.4, 0.4, 0.2], [0.2, 0.4, 0.4]]])
    d = decide(probs, np.array([[0.5, 0.5]]), threshold=0.5)
    assert int(d.head[0]) == 0 and int(d.index[0]) == 0 and bool(d.accepted[0])
    dt = decide(torch.tensor(probs), torch.tensor([[0.5, 0.5]]))
    assert int(dt.head[0]) == 0 and int(dt.index[0]) == 0


def test_decide__rejects_bad_threshold():
    with pytest.raises(ValueError):
        decide(np.ones((1, 2, 3)) / 3, np.ones((1, 2)), threshold=1.5)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kl__matches_torch_distributions(seed):
    g = torch.Generator().manual_seed(seed)
    alpha = 1.0 + torch.rand(16, 3, generator=g, dtype=torch.float64) * 20
    ours = kl_dirichlet_uniform(alpha)
    ref = kl_divergence(Dirichlet(alpha), Dirichlet(torch.ones_like(alpha)))
    torch.testing.assert_close(ours, ref, rtol=1e-9, atol=1e-9)


def test_kl__hand_computed_cases():
    assert float(kl_dirichlet_uniform(torch.ones(3, dtype=torch.float64))) == pytest.approx(0.0)
    # alpha = (2, 1, 1): lgamma(4) - lgamma(2) - lgamma(3) + (psi(2) - psi(4))
    #   = log 6 - log 2 + (1 - (1 + 1/2 + 1/3)) = log 3 - 5/6
    v = kl_dirichlet_uniform(torch.tensor([2.0, 1.0, 1.0], dtype=torch.float64))
    assert float(v) == pytest.approx(math.log(3) - 5 / 6, abs=1e-12)


def test_evidential_loss__nll_in_range_only():
    # left label 0 with alpha (3,1,2): p0 = 1/2 -> nll log 2; right label 1, alpha (1,1,1): log 3.
    e = torch.tensor([[[2.0, 0.0, 1.0], [0.0, 0.0, 0.0]]])
    ml, kld = evidential_loss(e, torch.tensor([[0, 1]]))
    assert float(ml) == pytest.approx(math.log(2) + math.log(3), abs=1e-6)
    assert float(kld) == 0.0


def test_evidential_loss__out_of_range_and_unknown_give_only_kl():
    e = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0], [5.0, 0.0, 0.0]]])
    labels = torch.tensor([[3, -1], [7, 0]])
    ml, kld = evidential_loss(e, labels)
    kl_210 = math.log(3) - 5 / 6  # KL(Dir(2,1,1) || Dir(1))
    # sample 0: left out of range (KL of (2,1,1)), right unknown (KL of (1,1,1) = 0);
    # sample 1: left out of range (KL (2,1,1)), right in range label 0, p0 = 6/8.
    assert float(kld) == pytest.approx((kl_210 + 0 + kl_210) / 2, abs=1e-6)
    assert float(ml) == pytest.approx(-math.log(6 / 8) / 2, abs=1e-6)


def test_evidential_loss__kl_drives_out_of_range_towards_uncertainty_one():
    # Gradient descent on the KL alone (out-of-range labels) must reach u -> 1.
    e = torch.tensor([[[3.0, 0.5, 0.2], [2.0, 2.0, 0.0]]], requires_grad=True)
    opt = torch.optim.SGD([e], lr=0.5)
    for _ in range(300):
        _, kld = evidential_loss(e, torch.tensor([[4, 3]]))
        opt.zero_grad()
        kld.backward()
        opt.step()
        with torch.no_grad():
            e.clamp_(min=0.0)  # evidence is non-negative (ReLU output)
    _, _, u = dirichlet(e.detach())
    assert bool((u > 0.97).all()), u


def test_evidential_loss__bad_labels():
    e = torch.zeros(2, 2, 3)
    with pytest.raises(ValueError):
        evidential_loss(e, torch.tensor([[0, -2], [0, 0]]))
    with pytest.raises(ValueError):
        evidential_loss(e, torch.zeros(2, 2))
    with pytest.raises(ValueError):
        evidential_loss(e, torch.zeros(3, 2, dtype=torch.long))


def test_geometric_loss__hand_computed_and_mask():
    vp = torch.tensor([[0.1, -0.2], [0.0, 0.0]])
    vp_gt = torch.tensor([[0.4, 0.2], [0.0, 0.0]])
    h = torch.tensor([[0.0, 1.0], [1.0, 0.0]])
    h_gt = torch.tensor([[0.6, 0.8], [0.0, 1.0]])
    # sample 0: 0.09 + 0.16 + (1 - 0.8) = 0.45; sample 1: 0 + (1 - 0) = 1
    assert float(geometric_loss(vp, h, vp_gt, h_gt)) == pytest.approx(0.725)
    valid = torch.tensor([True, False])
    assert float(geometric_loss(vp, h, vp_gt, h_gt, valid)) == pytest.approx(0.45)
    none = geometric_loss(vp, h, vp_gt, h_gt, torch.tensor([False, False]))
    assert float(none) == 0.0 and math.isfinite(float(none))


def test_w_schedule__paper_formula():
    assert w_schedule(0, 100) == 0.0
    assert w_schedule(25, 100) == pytest.approx(0.5)
    assert w_schedule(50, 100) == 1.0 and w_schedule(99, 100) == 1.0
    with pytest.raises(ValueError):
        w_schedule(1, 0)


def _out(e, vp, h):
    return EgoLaneOutput(e, vp, h, None)


def test_total_loss__combines_parts_with_w():
    e = torch.tensor([[[2.0, 0.0, 1.0], [1.0, 0.0, 0.0]]])
    out = _out(e, torch.tensor([[0.1, -0.2]]), torch.tensor([[0.0, 1.0]]))
    targets = {
        "labels": torch.tensor([[0, 5]]),
        "vp": torch.tensor([[0.4, 0.2]]),
        "horizon": torch.tensor([[0.6, 0.8]]),
        "geo_valid": torch.tensor([True]),
    }
    ml, kl, geo = math.log(2), math.log(3) - 5 / 6, 0.45
    for w in (0.0, 0.3, 1.0):
        loss, parts = total_loss(out, targets, w)
        assert float(loss) == pytest.approx(ml + w * kl + (1 - w) * geo, abs=1e-6)
        assert parts["ml"] == pytest.approx(ml, abs=1e-6)
        assert parts["geo"] == pytest.approx(geo, abs=1e-6)
        assert parts["zero_evidence"] == 0.0
    loss, parts = total_loss(out, targets, 0.3, geometry=False)
    assert float(loss) == pytest.approx(ml + 0.3 * kl, abs=1e-6) and "geo" not in parts


def test_zero_evidence_share__counts_dead_heads():
    e = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    assert zero_evidence_share(e) == pytest.approx(0.75)
