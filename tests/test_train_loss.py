"""The training loss (igevpp.training.loss): the official ``sequence_loss`` by hand and against the
official formula, masked pixels that contribute nothing (NaN included), and the ground-truth limits
each training set takes."""

import pytest
import torch
import torch.nn.functional as F

from igevpp.datasets import MIX_STAGES
from igevpp.training import (DATASET_GT_LIMITS, DATASETS, OFFICIAL, TrainError, iteration_weights, loss_limits,
                             sequence_loss)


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
    limits, limit = OFFICIAL["rt-igev"].gt_limits["sceneflow"]
    loss, _ = sequence_loss(gt + 2.0, preds, gt, valid, OFFICIAL["rt-igev"].init_weights, limits, limit)
    assert loss.item() == pytest.approx(1.5 + adjusted ** 2 + adjusted * 0.5 + 0.15, abs=1e-4)

    assert iteration_weights(22)[0] == pytest.approx(0.9 ** 15) and iteration_weights(22)[-1] == 1.0
    assert iteration_weights(1) == [1.0]  # the official formula divides by zero here
    zero, _ = sequence_loss([gt] * 3, [gt + 1], gt, torch.zeros_like(valid))  # nothing valid: 0, not NaN
    assert zero.item() == 0.0


@pytest.mark.parametrize("model", ["igev++", "rt-igev", "igev-stereo"])
def test_loss_and_gradients_equal_the_official_formula(model):
    generator = torch.Generator().manual_seed(0)
    gt = torch.rand(2, 1, 8, 16, generator=generator) * 800
    valid = (torch.rand(2, 8, 16, generator=generator) > 0.2).float()
    count = len(OFFICIAL[model].init_weights)
    init = [(gt + torch.randn(gt.shape, generator=generator) * 3).requires_grad_() for _ in range(count)]
    preds = [(gt + torch.randn(gt.shape, generator=generator) * 2).requires_grad_() for _ in range(4)]
    for ranges in ("sceneflow", "kitti"):
        limits, limit = OFFICIAL[model].gt_limits[ranges]
        ours, _ = sequence_loss(init if count > 1 else init[0], preds, gt, valid, OFFICIAL[model].init_weights,
                                limits, limit)
        grads = torch.autograd.grad(ours, init + preds)
        theirs = official_loss(init, preds, gt, valid, OFFICIAL[model].init_weights, limits, limit)
        expected = torch.autograd.grad(theirs, init + preds)
        assert ours.item() == pytest.approx(theirs.item(), rel=1e-5)
        assert all(torch.allclose(a, b, rtol=1e-5, atol=1e-9) for a, b in zip(grads, expected))


def test_nan_at_masked_pixels_gives_finite_gradients_and_the_official_loss():
    """NaN predictions where the official's indexing leaves pixels out (valid < 0.5, |gt| at or above a
    limit) change neither the loss nor the gradients of the others, and get a gradient of exactly 0."""
    generator = torch.Generator().manual_seed(3)
    gt = torch.rand(2, 1, 8, 16, generator=generator, dtype=torch.float64) * 900  # some above 384 and 700
    valid = (torch.rand(2, 8, 16, generator=generator, dtype=torch.float64) > 0.3).double()
    gt[0, 0, 0, :4] = float("nan")  # a NaN ground truth where valid is 0, as a loader may leave it
    valid[0, 0, :4] = 0
    limits, limit = OFFICIAL["igev++"].gt_limits["sceneflow"]
    weights = OFFICIAL["igev++"].init_weights
    finite = [gt.nan_to_num() + torch.randn(gt.shape, generator=generator, dtype=torch.float64) for _ in range(7)]
    poisoned = []
    for pred, bound in zip(finite, list(limits) + [limit] * 4):
        outside = (valid.unsqueeze(1) < 0.5) | ~(gt.abs() < bound)  # what the official's indexing drops
        assert outside.any() and not outside.all()
        poisoned.append(torch.where(outside, torch.full_like(pred, float("nan")), pred).requires_grad_())
    ours, _ = sequence_loss(poisoned[:3], poisoned[3:], gt, valid, weights, limits, limit)
    grads = torch.autograd.grad(ours, poisoned)

    reference = [p.detach().clone().requires_grad_() for p in finite]
    theirs = official_loss(reference[:3], reference[3:], gt.nan_to_num(), valid, weights, limits, limit)
    expected = torch.autograd.grad(theirs, reference)
    assert torch.isfinite(ours) and ours.item() == pytest.approx(theirs.item(), rel=1e-12)
    for grad, want, pred in zip(grads, expected, poisoned):
        assert torch.isfinite(grad).all()
        assert torch.equal(grad[pred.isnan()], torch.zeros_like(grad[pred.isnan()]))  # exactly nothing
        assert torch.allclose(grad, want, rtol=1e-12, atol=1e-15)


def official_branch(model, dataset):
    """train_stereo.py's rule, written out: 192 px everywhere when "kitti" or "eth3d" is in the training
    set's name, else IGEV++'s 192/384/700 (iterations 700); train_stereo_rt.py and IGEV-Stereo's
    train_stereo.py (its ``sequence_loss(..., max_disp=192)``): 192 px always."""
    if model in ("rt-igev", "igev-stereo"):
        return (192,), 192
    if "kitti" in dataset or "eth3d" in dataset:
        return (192, 192, 192), 192
    return (192, 384, 700), 700


@pytest.mark.parametrize("model", ["igev++", "rt-igev", "igev-stereo"])
def test_loss_limits_follow_the_dataset(model):
    # every --dataset name has its limits, mix one per --stage (named as the official --train_datasets)
    assert set(DATASETS) - {"mix"} | set(MIX_STAGES) == set(DATASET_GT_LIMITS)
    for dataset in DATASET_GT_LIMITS:
        chosen = loss_limits(model, dataset)
        assert (chosen.init_max_disps, chosen.max_disp) == official_branch(model, dataset), dataset
        assert chosen.note is None
    for stage in MIX_STAGES:
        chosen = loss_limits(model, "mix", stage=stage)
        assert (chosen.init_max_disps, chosen.max_disp) == official_branch(model, stage), stage
    with pytest.raises(TrainError, match="--dataset mix --stage none: no loss limits"):
        loss_limits(model, "mix", stage="none")
    # --gt-limits overrides, and says so where it changes the limits (RT-IGEV's branches are the same)
    override = loss_limits(model, "kitti", "sceneflow")
    assert (override.init_max_disps, override.max_disp) == official_branch(model, "sceneflow")
    if model == "igev++":
        assert "--gt-limits sceneflow" in override.note and "--dataset kitti" in override.note
        assert "192/192/192" in override.note and "192/384/700" in override.note
    else:
        assert override.note is None
    assert loss_limits(model, "sceneflow", "sceneflow").note is None
    with pytest.raises(TrainError, match="--gt-limits"):
        loss_limits(model, "vkitti2-like-new-set")
    assert loss_limits(model, "vkitti2-like-new-set", "kitti").max_disp == 192
    # IGEV-Stereo's loss takes --max_disp (its sequence_loss(max_disp=args.max_disp)); the others' keep theirs
    widened = loss_limits(model, "kitti", max_disp=256)
    if model == "igev-stereo":
        assert (widened.init_max_disps, widened.max_disp) == ((256,), 256)
    else:
        assert (widened.init_max_disps, widened.max_disp) == official_branch(model, "kitti")
