"""The native networks' memory-lean training: the ConvGRU step that saves less (GRUStep) and the final
upsampling recomputed in the backward give the official values and gradients, and save what they say."""

import pytest
import torch

from igevpp.bench import saved_for_backward
from igevpp.models import IGEVPlusPlus, RTIGEV
from igevpp.models.gru_training import GRUStep
from igevpp.models.update import ConvGRU

HIDDEN, INPUTS = 8, 12


def saved_activation_bytes(fn, parameters):
    """``(fn's result, bytes of the tensors autograd saves while it runs, parameters left out)``."""
    out, totals = saved_for_backward(fn, exclude=parameters)
    return out, sum(totals.values())


def gru_inputs(dtype, seed=0):
    generator = torch.Generator().manual_seed(seed)
    shape = (2, HIDDEN, 5, 7)
    h = torch.randn(shape, generator=generator, dtype=torch.float64).to(dtype).requires_grad_()
    x = [torch.randn(2, n, 5, 7, generator=generator, dtype=torch.float64).to(dtype).requires_grad_() for n in (7, 5)]
    context = [torch.randn(shape, generator=generator, dtype=torch.float64).to(dtype).requires_grad_()
               for _ in range(3)]
    return h, context, x


def test_gru_step_gradcheck():
    torch.manual_seed(0)
    gru = ConvGRU(HIDDEN, INPUTS).double()
    h, context, (a, b) = gru_inputs(torch.float64)
    weights = [p.detach().clone().requires_grad_() for conv in (gru.convz, gru.convr, gru.convq)
               for p in (conv.weight, conv.bias)]

    def step(h, cz, cr, cq, *rest):
        return GRUStep.apply(h, cz, cr, cq, *rest[:6], 1, torch.float64, *rest[6:])

    assert torch.autograd.gradcheck(step, (h, *context, *weights, a, b))


def test_gru_step_gives_the_official_values_and_gradients_fp64():
    torch.manual_seed(0)
    gru = ConvGRU(HIDDEN, INPUTS).double()
    h, context, x = gru_inputs(torch.float64)
    official, lean = gru(h, context, *x), gru(h, context, *x, lean=True)
    assert type(lean.grad_fn).__name__ == "GRUStepBackward" and torch.equal(lean, official)  # official ops, bitwise
    inputs = [h, *context, *x, *gru.parameters()]
    expected = torch.autograd.grad((official * official).sum(), inputs)
    got = torch.autograd.grad((lean * lean).sum(), inputs)
    for g, e in zip(got, expected):
        assert g.dtype == e.dtype and g.shape == e.shape
        assert ((g - e).abs().max() / e.abs().max()).item() < 1e-13


@pytest.mark.parametrize("hidden_dtype", [torch.bfloat16, torch.float32])
def test_gru_step_under_bf16_autocast_gives_the_official_values_and_dtypes(hidden_dtype):
    """bf16 autocast as the networks run it (a bf16 hidden state, an fp32 input among bf16 ones; and
    an fp32 hidden state): the official output bitwise, gradients of the inputs' dtypes as accurate
    as the official's against the float64 truth (bf16 rounding: ~1e-2 of the largest)."""
    torch.manual_seed(0)
    gru = ConvGRU(HIDDEN, INPUTS)
    h, context, (a, b) = gru_inputs(torch.bfloat16)
    h = h.detach().to(hidden_dtype).requires_grad_()
    a = a.detach().float().requires_grad_()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        official, lean = gru(h, context, a, b), gru(h, context, a, b, lean=True)
    assert lean.dtype == official.dtype and torch.equal(lean, official)
    inputs = [h, *context, a, b, *gru.parameters()]
    expected = torch.autograd.grad(official.float().square().sum(), inputs)
    got = torch.autograd.grad(lean.float().square().sum(), inputs)
    exact_gru = ConvGRU(HIDDEN, INPUTS).double()
    exact_gru.load_state_dict(gru.state_dict())
    exact_inputs = [t.detach().double().requires_grad_() for t in (h, *context, a, b)]
    exact_h, exact_context, exact_x = exact_inputs[0], exact_inputs[1:4], exact_inputs[4:]
    truth = torch.autograd.grad(exact_gru(exact_h, exact_context, *exact_x).square().sum(),
                                exact_inputs + list(exact_gru.parameters()))
    for g, e, t in zip(got, expected, truth):
        assert g.dtype == e.dtype
        scale = t.abs().max()
        assert (g.double() - t).abs().max() / scale < 2 * max((e.double() - t).abs().max() / scale, 4e-3)


def test_gru_step_saves_hx_once_and_the_gates():
    """Saved for the backward: ``[h, x]`` once and ``z``, ``r``, ``q``, against the official sequence's
    two concatenations and five gate tensors."""
    torch.manual_seed(0)
    gru = ConvGRU(HIDDEN, INPUTS)
    h, context, x = gru_inputs(torch.float32)
    params = list(gru.parameters())
    _, official = saved_activation_bytes(lambda: gru(h, context, *x), params)
    _, lean = saved_activation_bytes(lambda: gru(h, context, *x, lean=True), params)
    pixels = 2 * 5 * 7 * 4  # batch x height x width x fp32 bytes
    assert lean == (HIDDEN + INPUTS + 3 * HIDDEN) * pixels
    assert official == (2 * (HIDDEN + INPUTS) + 5 * HIDDEN) * pixels


@pytest.mark.parametrize("network", [IGEVPlusPlus, RTIGEV])
def test_native_training_saves_less_and_updates_statistics_once(network):
    """A native training step saves less than the reference's for its backward (IGEV++: the final
    upsampling recomputed; both: the lean GRU step) and leaves the BatchNorm statistics where the
    reference leaves them (RT-IGEV's upsampling, with BatchNorms, is not recomputed)."""
    torch.manual_seed(0)
    model = network().double().train()
    start = {k: v.clone() for k, v in model.state_dict().items()}
    generator = torch.Generator().manual_seed(3)
    images = [torch.rand(1, 3, 32, 64, generator=generator, dtype=torch.float64) * 255 for _ in range(2)]
    saved, stats = {}, {}
    for backend in ("reference", "native"):
        model.load_state_dict(start)
        model.backend = backend
        _, saved[backend] = saved_activation_bytes(lambda: model(*images, iters=3), list(model.parameters()))
        stats[backend] = {k: v.clone() for k, v in model.state_dict().items() if "running" in k}
    assert saved["native"] < saved["reference"]
    assert stats["native"].keys() == stats["reference"].keys()
    for key, value in stats["reference"].items():
        assert torch.allclose(stats["native"][key], value, rtol=1e-12, atol=1e-12), key
