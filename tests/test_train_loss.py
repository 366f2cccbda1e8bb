"""The training loss (igevpp.training.loss): the official ``sequence_loss`` by hand and against the
official formula."""

import pytest
import torch
import torch.nn.functional as F

from igevpp.training import OFFICIAL, iteration_weights, sequence_loss


def official_loss(init_disps, iter_preds, gt, valid, weights, limits, limit, gamma=0.9):
    """The official ``sequence_loss`` written out: boolean-mask indexing, ``F.smooth_l1_loss`` means,
    the iteration weight ``(gamma ** (15 / (n - 1))) ** (n - i - 1)``."""
    mag = torch.sum(gt ** 2, dim=1).sqrt()
    loss = 0.0
    for pred, weight, lim in zip(init_disps, weights, limits):
        m = ((valid >= 0.5) & (mag < lim)).unsqueeze(1)
        loss = loss + weight * F.smooth_l1_loss(pred[m], gt[m], reduction="mean")
    m = ((valid >= 0.5) & (mag < limit)).unsqueeze(1)
    n = len(iter_preds)
    for i, pred in enumerate(iter_preds):
        loss = loss + (gamma ** (15 / (n - 1))) ** (n - i - 1) * (pred - gt).abs()[m].mean()
    return loss


def test_loss_hand_computed():
    inf = float("inf")
    gt = torch.tensor([[[[1.0, 2.0, 800.0], [inf, 250.0, 500.0]]]])
    valid = torch.tensor([[[1.0, 1.0, 1.0], [0.0, 1.0, 1.0]]])
    # IGEV++ Scene Flow masks: |gt| < 192 -> {1, 2}; < 384 -> {1, 2, 250}; < 700 -> {1, 2, 250, 500}
    init = [gt + 0.5, gt + 2.0, gt - 0.3]  # smooth-L1 0.125, 1.5, 0.045 on every pixel
    offsets = torch.tensor([[[[0.1, -0.2, 5.0], [7.0, 0.3, -0.4]]]])
    preds = [gt + 1.0, gt - 0.5, gt + offsets]  # L1 means 1, 0.5, (0.1 + 0.2 + 0.3 + 0.4) / 4
    loss, metrics = sequence_loss(init, preds, gt, valid)
    adjusted = 0.9 ** (15 / 2)
    expected = 1.0 * 0.125 + 0.5 * 1.5 + 0.2 * 0.045 + adjusted ** 2 * 1.0 + adjusted * 0.5 + 0.25
    assert loss.item() == pytest.approx(expected, abs=1e-4)  # fp32: gt + offset rounds near 500
    assert metrics["epe"].item() == pytest.approx(0.25, abs=1e-4)
    assert metrics["1px"].item() == 1.0 and metrics["3px"].item() == 1.0

    # RT-IGEV: one initial disparity, weight 1, everything masked at 192 -> {1, 2}
    limits, limit = OFFICIAL["rt-igev"]["gt_limits"]["sceneflow"]
    loss, _ = sequence_loss(gt + 2.0, preds, gt, valid, OFFICIAL["rt-igev"]["init_weights"], limits, limit)
    assert loss.item() == pytest.approx(1.5 + adjusted ** 2 + adjusted * 0.5 + 0.15, abs=1e-4)

    assert iteration_weights(22)[0] == pytest.approx(0.9 ** 15) and iteration_weights(22)[-1] == 1.0
    assert iteration_weights(1) == [1.0]  # the official formula divides by zero here
    zero, _ = sequence_loss([gt] * 3, [gt + 1], gt, torch.zeros_like(valid))  # nothing valid: 0, not NaN
    assert zero.item() == 0.0


@pytest.mark.parametrize("model", ["igev++", "rt-igev"])
def test_loss_and_gradients_equal_the_official_formula(model):
    generator = torch.Generator().manual_seed(0)
    gt = torch.rand(2, 1, 8, 16, generator=generator) * 800
    valid = (torch.rand(2, 8, 16, generator=generator) > 0.2).float()
    count = len(OFFICIAL[model]["init_weights"])
    init = [(gt + torch.randn(gt.shape, generator=generator) * 3).requires_grad_() for _ in range(count)]
    preds = [(gt + torch.randn(gt.shape, generator=generator) * 2).requires_grad_() for _ in range(4)]
    for ranges in ("sceneflow", "kitti"):
        limits, limit = OFFICIAL[model]["gt_limits"][ranges]
        ours, _ = sequence_loss(init if count > 1 else init[0], preds, gt, valid, OFFICIAL[model]["init_weights"],
                                limits, limit)
        grads = torch.autograd.grad(ours, init + preds)
        theirs = official_loss(init, preds, gt, valid, OFFICIAL[model]["init_weights"], limits, limit)
        expected = torch.autograd.grad(theirs, init + preds)
        assert ours.item() == pytest.approx(theirs.item(), rel=1e-5)
        assert all(torch.allclose(a, b, rtol=1e-5, atol=1e-9) for a, b in zip(grads, expected))
