"""Non-finite training steps (igevpp.training.step): skipped on the device in every precision, leaving
the weights and the AdamW state exactly as they were, counted in the progress and the curves, and a run
stopped after --max-nonfinite-steps in a row."""

import io
import json
import math

import pytest
import torch
from torch import nn

from helpers import TINY_TRAIN, one_thread, parse_train  # noqa: F401 (one_thread: a fixture)
from igevpp.data import SyntheticStereo
from igevpp.training import build_optimizer, data, optimizer_step, run_train, train

pytestmark = pytest.mark.usefixtures("one_thread")


def test_a_non_finite_step_changes_nothing_and_the_next_is_the_reference_adamw():
    torch.manual_seed(0)
    model = nn.Sequential(nn.Linear(6, 5), nn.Linear(5, 3))
    optimizer, scheduler = build_optimizer(model, lr=1e-2, wdecay=1e-2, num_steps=10)
    scaler = torch.amp.GradScaler("cpu", enabled=False)
    start = [p.detach().clone() for p in model.parameters()]
    generator = torch.Generator().manual_seed(1)
    grads = [[torch.randn(p.shape, generator=generator) * 3 for p in model.parameters()] for _ in range(3)]
    grads[1][0][2, 1] = float("inf")
    grads[1][1][0] = float("nan")
    lrs, skipped = [], []
    for step_grads in grads:
        for p, g in zip(model.parameters(), step_grads):
            p.grad = g.clone()
        lrs.append(optimizer.param_groups[0]["lr"])
        if len(skipped) == 1:
            before = ([p.detach().clone() for p in model.parameters()],
                      {k: {n: t.clone() for n, t in v.items()} for k, v in optimizer.state_dict()["state"].items()})
        skipped.append(bool(optimizer_step(list(model.parameters()), optimizer, scheduler, scaler, 1.0)))
        if len(skipped) == 2:  # the non-finite step: weights and AdamW moments and step count untouched
            assert all(torch.equal(a, p) for a, p in zip(before[0], model.parameters()))
            after = optimizer.state_dict()["state"]
            assert all(torch.equal(before[1][k][n], after[k][n]) for k in after for n in after[k])
            assert all(torch.isfinite(t).all() for v in after.values() for t in v.values())
    assert skipped == [False, True, False] and scheduler.last_epoch == 3  # the schedule goes on, as officially

    # oracle: float64 AdamW written out (decoupled weight decay, bias correction by the applied steps'
    # count), clipping to norm 1, on the two finite steps at the learning rates they were taken with
    params = [p.double() for p in start]
    moments = [[torch.zeros_like(p), torch.zeros_like(p)] for p in params]
    for count, (step_grads, lr) in enumerate(((grads[0], lrs[0]), (grads[2], lrs[2])), 1):
        step_grads = [g.double() for g in step_grads]
        norm = math.sqrt(sum((g ** 2).sum().item() for g in step_grads))
        step_grads = [g * min(1.0, 1.0 / (norm + 1e-6)) for g in step_grads]
        for p, g, (m, v) in zip(params, step_grads, moments):
            p.mul_(1 - lr * 1e-2)
            m.mul_(0.9).add_(g, alpha=0.1)
            v.mul_(0.999).addcmul_(g, g, value=0.001)
            denom = (v / (1 - 0.999 ** count)).sqrt() + 1e-8
            p.sub_(lr / (1 - 0.9 ** count) * m / denom)
    for ours, want in zip(model.parameters(), params):
        torch.testing.assert_close(ours.detach().double(), want, rtol=1e-6, atol=1e-7)


class Poisoned(SyntheticStereo):
    """Synthetic pairs whose left image has an infinite pixel: every step on them is non-finite."""

    def __getitem__(self, index):
        left, right, disp, valid = super().__getitem__(index)
        left[0, 3, 5] = float("inf")
        return left, right, disp, valid


def _state(path):
    state = torch.load(path, weights_only=True)
    return state, state["model"], state["optimizer"]["state"]


@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_a_poisoned_step_is_skipped_counted_and_a_streak_stops_the_run(tmp_path, monkeypatch, capsys, precision):
    monkeypatch.setitem(data.DATASETS, "poisoned", lambda args: Poisoned(args.image_size, 64, 16, seed=args.seed))
    common = [*TINY_TRAIN, "--precision", precision, "--batch-size", "1", "--num-steps", "6", "--save-every", "100",
              "--log-every", "1", "--logdir", str(tmp_path)]
    first = train(parse_train(*common, "--stop-at", "1"), stream=io.StringIO())
    state1, model1, adam1 = _state(first["state"])

    out = io.StringIO()
    second = train(parse_train(*common, "--dataset", "poisoned", "--gt-limits", "sceneflow", "--resume",
                               "--stop-at", "2"), stream=out)
    state2, model2, adam2 = _state(second["state"])
    assert second["skipped"] == 1 and state2["skipped"] == 1 and state2["step"] == 2
    assert all(torch.equal(model1[k], model2[k]) for k in model1)  # RT-IGEV's BatchNorm statistics too
    assert set(adam1) == set(adam2)
    for index in adam1:
        for name in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(adam1[index][name], adam2[index][name]) and torch.isfinite(adam2[index][name]).all()
    assert state2["scheduler"]["last_epoch"] == 2
    assert "step 2/6  loss nan" in out.getvalue() and "skipped 1 " in out.getvalue()
    rows = [json.loads(line) for line in open(second["curves"])]
    assert [(r["step"], r["skipped"], r["loss"]) for r in rows] == [(1, 0, rows[0]["loss"]), (2, 1, None)]
    assert math.isfinite(rows[0]["loss"])

    capsys.readouterr()
    assert run_train(parse_train(*common, "--dataset", "poisoned", "--gt-limits", "sceneflow", "--resume",
                                 "--max-nonfinite-steps", "2")) == 2
    error = capsys.readouterr().err
    assert "igev train: error: 2 non-finite steps in a row by step 4" in error
    assert f"the last checkpoint is {second['state']}" in error and "--max-nonfinite-steps 2" in error
