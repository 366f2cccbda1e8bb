"""The networks: official state-dict names, official outputs, backends, checkpoints, output structure.

``tests/data/official_state_dict_keys.json`` lists the official models' state-dict entries (name,
shape, dtype when not fp32) and ``tests/data/official_outputs.pt`` holds the official models' outputs
on two small images with every state-dict tensor set by :func:`deterministic_state`; both were made
from gangweix/IGEV-plusplus (see the fixture's ``about``). ``tests/data/official_outputs_igev_stereo.pt``
holds IGEV-Stereo's (gangweix/IGEV, made the same way on the same images; its ``about``). The
official code is not needed here.
"""

import argparse
import json
import math
import os
import zlib
from collections import OrderedDict

import pytest
import torch
from torch import nn

import igevpp
from igevpp import CheckpointMismatchError, load_checkpoint
from igevpp.models import IGEVPlusPlus, IGEVStereo, MobileNetV2, RTIGEV
from igevpp.models.extractor import MultiBasicEncoder
from igevpp.models.update import ConvGRU
from igevpp.registry import MODELS as REGISTRY

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")
MODELS = {name: spec.cls for name, spec in REGISTRY.items()}


def deterministic_state(state):
    """Every floating tensor of ``state`` from a hash of its name and index (no RNG: the same values in
    any torch version); BatchNorm statistics kept plausible (positive variances)."""
    out = OrderedDict()
    for name, tensor in state.items():
        if not tensor.is_floating_point():
            out[name] = tensor.clone()
            continue
        seed = zlib.crc32(name.encode()) % 100003
        x = torch.sin(torch.arange(tensor.numel(), dtype=torch.float64) * 12.9898 + seed * 78.233) * 43758.5453
        u = (2.0 * (x - torch.floor(x)) - 1.0).reshape(tensor.shape)
        if name.endswith("running_var"):
            value = 1.0 + 0.5 * u
        elif name.endswith("running_mean"):
            value = 0.1 * u
        elif tensor.dim() == 1 and name.endswith("weight"):
            value = 1.0 + 0.1 * u
        elif tensor.dim() == 1:
            value = 0.05 * u
        else:
            value = u * math.sqrt(3.0 / (tensor.numel() // tensor.shape[0]))
        out[name] = value.to(tensor.dtype)
    return out


def flatten(outputs):
    if isinstance(outputs, torch.Tensor):
        return [outputs]
    return [t for item in outputs for t in flatten(item)]


def max_rel(actual, expected):
    return ((actual.double() - expected.double()).abs().max() / expected.double().abs().max().clamp_min(1e-12)).item()


@pytest.fixture(scope="module")
def official():
    outputs = torch.load(os.path.join(DATA, "official_outputs.pt"), weights_only=True)
    stereo = torch.load(os.path.join(DATA, "official_outputs_igev_stereo.pt"), weights_only=True)
    assert stereo["iters"] == outputs["iters"]  # and the same images (its "about")
    outputs["igev-stereo"] = stereo["igev-stereo"]
    return outputs


@pytest.fixture(scope="module", params=sorted(MODELS))
def named_model(request):
    """One model per network (the backend is switched per test through ``model.backend``)."""
    torch.manual_seed(0)
    return request.param, MODELS[request.param]()


def images(batch=1, height=32, width=64, seed=0):
    generator = torch.Generator().manual_seed(seed)
    left = torch.rand(batch, 3, height, width + 8, generator=generator) * 255
    return left[..., 8:].contiguous(), left[..., :-8].contiguous()


def test_state_dict_names_and_shapes_are_the_official(named_model):
    name, model = named_model
    with open(os.path.join(DATA, "official_state_dict_keys.json")) as f:
        expected = json.load(f)[name]
    ours = [[key, list(t.shape)] + ([str(t.dtype).replace("torch.", "")] if t.dtype != torch.float32 else [])
            for key, t in model.state_dict().items()]
    assert ours == expected  # same names, shapes, dtypes, in the official order


@pytest.mark.parametrize("backend", ["native", "reference"])
def test_outputs_equal_the_official(named_model, official, backend):
    name, model = named_model
    model.backend = backend
    state = deterministic_state(model.state_dict())
    image1, image2 = (im.float() for im in official["images"])
    iters = official["iters"]
    assert load_checkpoint(model, state).ok  # strict
    model.eval()
    with torch.no_grad():
        outputs = flatten(model(image1, image2, iters=iters))
        final = model(image1, image2, iters=iters, test_mode=True)
    expected = official[name]["eval"]
    assert [o.shape for o in outputs] == [e.shape for e in expected]
    for got, want in zip(outputs, expected):
        assert max_rel(got, want) < 1e-5
    assert torch.allclose(final, outputs[-1], rtol=0, atol=1e-6 * outputs[-1].abs().max().item())

    # Train mode normalises by batch statistics over a few pixels (2 x 4 at 1/16 of this image), so
    # fp32 rounding grows to ~1e-4 of the output and two fp32 runs agree only to their CPUs' summation
    # orders. The oracle: the exact (float64, reference-op) result of the same network. Ours must be
    # closer to the official fp32 outputs than those are to the exact ones.
    model.train()
    with torch.no_grad():
        outputs = flatten(model(image1, image2, iters=iters))
    model.load_state_dict(state)  # train mode moved the BatchNorm statistics
    model.double().backend = "reference"
    with torch.no_grad():
        exact = flatten(model(image1.double(), image2.double(), iters=iters))
    model.float().load_state_dict(state)
    model.backend = backend
    for got, want, truth in zip(outputs, official[name]["train"], exact):
        assert max_rel(got, want) < max_rel(want, truth)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_on_cuda_native_equals_reference_and_the_official(named_model, official):
    """The CUDA kernels inside the network: the same outputs as the reference ops on the same card
    (deterministic fp32 cuDNN, so only our ops differ), and the official CPU outputs."""
    name, model = named_model
    state = deterministic_state(model.state_dict())
    image1, image2 = (im.float().cuda() for im in official["images"])
    flags = (torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.deterministic)
    torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.deterministic = True
    results = {}
    try:
        for backend in ("native", "reference"):
            model.load_state_dict(state)
            model.backend = backend
            model.cuda().eval()
            with torch.no_grad():
                results[backend] = flatten(model(image1, image2, iters=official["iters"]))
    finally:
        (torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32,
         torch.backends.cudnn.deterministic) = flags
        model.cpu().load_state_dict(state)
        model.backend = "native"
    for native, ref, want in zip(results["native"], results["reference"], official[name]["eval"]):
        assert max_rel(native, ref) < 1e-5
        assert max_rel(native.cpu(), want) < 1e-4  # cuDNN's summation orders, not the CPU's


def _run_backends(model, image1, image2, dtype, backward):
    """Outputs (and parameter gradients) of ``model`` in train mode with each backend, same start state."""
    model.to(dtype).train()
    start = deterministic_state(model.state_dict())
    results = {}
    for backend in ("native", "reference"):
        model.load_state_dict(start)
        model.backend = backend
        model.zero_grad()
        with torch.set_grad_enabled(backward):
            outputs = flatten(model(image1.to(dtype), image2.to(dtype), iters=2))
        if backward:
            sum((i + 1) * o.abs().mean() for i, o in enumerate(outputs)).backward()
        results[backend] = outputs, {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
    model.float().zero_grad()
    model.backend = "native"
    return results["native"], results["reference"]


def _max_grad_diff(grads, expected):
    assert grads.keys() == expected.keys() and len(expected) > 100
    scale = max(g.abs().max().item() for g in expected.values())
    return max((grads[k] - g).abs().max().item() for k, g in expected.items()) / scale


def test_backends_agree_in_fp64_with_gradients(named_model):
    """fp64, train mode: the ops and their references agree to rounding, in the outputs and in every
    parameter gradient. (In fp32 the gradients of these small random networks are ill-conditioned:
    torch's own conv backward with 1 or 2 threads differs by ~4e-3 of the largest gradient.)"""
    _, model = named_model
    (outputs, grads), (expected, expected_grads) = _run_backends(model, *images(seed=1), torch.float64, True)
    assert all(max_rel(a, b) < 1e-10 for a, b in zip(outputs, expected))
    assert _max_grad_diff(grads, expected_grads) < 1e-10


def test_output_structure(named_model):
    name, model = named_model
    model.eval()
    image1, image2 = images(batch=2, height=64, width=64, seed=2)
    with torch.no_grad():
        final = model(image1, image2, iters=3, test_mode=True)
        init, preds = model(image1, image2, iters=3)
    assert final.shape == (2, 1, 64, 64) and final.dtype == torch.float32 and torch.isfinite(final).all()
    assert isinstance(preds, list) and len(preds) == 3 and all(p.shape == (2, 1, 64, 64) for p in preds)
    if name == "igev++":
        assert isinstance(init, list) and len(init) == 3 and all(d.shape == (2, 1, 64, 64) for d in init)
    else:
        assert isinstance(init, torch.Tensor) and init.shape == (2, 1, 64, 64)
    assert torch.equal(final, preds[-1])


@pytest.mark.parametrize("cls", [IGEVPlusPlus, IGEVStereo])
def test_corr_from_features_equals_stored(cls):
    model = cls().eval()
    image1, image2 = images(seed=3)
    with torch.no_grad():
        stored = model(image1, image2, iters=2, test_mode=True)
        model.corr_mode = "features"
        on_the_fly = model(image1, image2, iters=2, test_mode=True)
    assert max_rel(on_the_fly, stored) < 1e-5


def assert_backends_agree(model, image1, image2, iters):
    """Eval-mode outputs of ``model`` with the native ops and with their references, within 1e-5 relative."""
    outputs = {}
    with torch.no_grad():
        for backend in ("native", "reference"):
            model.backend = backend
            outputs[backend] = flatten(model(image1, image2, iters=iters))
    for a, b in zip(outputs["native"], outputs["reference"]):
        assert max_rel(a, b) < 1e-5


def test_igevpp_unfused_ranges_agree_across_backends():
    """Ranges the fused op does not cover (m != 2 s) build the full volume and run the patch convs."""
    model = IGEVPlusPlus(s_disp_range=24, max_disp=384, m_disp_range=64, l_disp_range=96).eval()
    assert_backends_agree(model, *images(seed=4), iters=1)


@pytest.mark.parametrize("kwargs", [dict(n_gru_layers=1), dict(n_gru_layers=2, corr_levels=3, corr_radius=2)])
def test_igev_stereo_other_configurations_agree_across_backends(kwargs):
    """Fewer GRU levels, another pyramid and radius: the state dict follows the official construction
    (context convs per GRU level, the motion encoder's input channels) and both backends agree."""
    torch.manual_seed(0)
    model = IGEVStereo(**kwargs).eval()
    state = model.state_dict()
    assert len(model.context_zqr_convs) == kwargs["n_gru_layers"]
    taps = 2 * kwargs.get("corr_radius", 4) + 1
    assert state["update_block.encoder.convc1.weight"].shape[1] == kwargs.get("corr_levels", 2) * taps * 9
    assert_backends_agree(model, *images(seed=6), iters=2)


def test_mixed_precision_runs_and_returns_fp32():
    model = RTIGEV(mixed_precision=True, precision_dtype="bfloat16").eval()  # half-precision CPU convs are slow
    image1, image2 = images(seed=5)
    with torch.no_grad():
        low = model(image1, image2, iters=1, test_mode=True)
        model.mixed_precision = False
        full = model(image1, image2, iters=1, test_mode=True)
    assert low.dtype == torch.float32 and torch.isfinite(low).all()
    assert (low - full).abs().max() <= 0.1 * full.abs().max() + 1e-3


def test_constructor_arguments():
    namespace = argparse.Namespace(hidden_dims=[128] * 3, n_gru_layers=2, corr_radius=4, corr_levels=2, n_downsample=2,
                                   max_disp=768, mixed_precision=True, precision_dtype="float16", lr=2e-4,
                                   batch_size=8, restore_ckpt=None)
    model = IGEVPlusPlus.from_args(namespace, backend="reference")
    assert model.n_gru_layers == 2 and model.mixed_precision and model.backend == "reference"
    assert len(model.context_zqr_convs) == 2
    assert RTIGEV(hidden_dim=[96]).hidden_dim == 96
    with pytest.raises(ValueError, match="backend"):
        RTIGEV(backend="cuda")
    with pytest.raises(ValueError, match="corr_levels"):
        IGEVPlusPlus(corr_levels=3)
    with pytest.raises(ValueError, match="precision_dtype"):
        RTIGEV(precision_dtype=torch.int8)
    with pytest.raises(ValueError, match="multiples of 32"):
        RTIGEV()(torch.zeros(1, 3, 40, 64), torch.zeros(1, 3, 40, 64))
    # IGEV-Stereo's train_stereo.py arguments (other fields ignored)
    namespace = argparse.Namespace(hidden_dims=[128] * 3, n_gru_layers=2, corr_levels=2, corr_radius=4, n_downsample=2,
                                   max_disp=192, mixed_precision=True, precision_dtype="float16", train_iters=22,
                                   image_size=[320, 736])
    model = IGEVStereo.from_args(namespace, backend="reference")
    assert model.n_gru_layers == 2 and model.max_disp == 192 and model.mixed_precision and model.backend == "reference"
    with pytest.raises(ValueError, match="IGEVStereo: corr_levels must be an int >= 1, got 0"):
        IGEVStereo(corr_levels=0)
    with pytest.raises(ValueError, match=r"IGEVStereo: hidden_dims must have three entries .* got \[128\]"):
        IGEVStereo(hidden_dims=[128])
    with pytest.raises(ValueError, match="IGEVStereo: corr_mode"):
        IGEVStereo(corr_mode="lazy")


def test_mobilenetv2_is_timm_shaped():
    net = MobileNetV2().eval()
    # timm's mobilenetv2_100 with features_only has 1811712 parameters; its state dict loads with strict=True
    assert sum(p.numel() for p in net.parameters()) == 1811712
    assert "blocks.6.0.conv_pwl.weight" in net.state_dict() and "blocks.0.0.conv_dw.weight" in net.state_dict()
    with torch.no_grad():
        features = net(torch.zeros(1, 3, 64, 64))
    assert [f.shape[1] for f in features] == [16, 24, 32, 64, 96, 160, 320]
    assert [f.shape[-1] for f in features] == [32, 16, 8, 4, 4, 2, 2]


def test_official_format_checkpoint_round_trip(named_model, tmp_path):
    """A checkpoint as the official training saves it (``nn.DataParallel``'s ``module.`` names, the
    official key list) loads strictly into a fresh network and gives the saving network's outputs."""
    name, model = named_model
    model.backend = "native"
    state = deterministic_state(model.state_dict())
    with open(os.path.join(DATA, "official_state_dict_keys.json")) as f:
        assert [key for key, *_ in json.load(f)[name]] == list(state)
    path = tmp_path / f"{name}.pth"
    torch.save(OrderedDict(("module." + k, v) for k, v in state.items()), path)
    fresh = MODELS[name]()
    report = load_checkpoint(fresh, str(path))
    assert report.ok and report.loaded == len(state) and report.stripped_prefix == "module."
    assert load_checkpoint(model, state).ok
    image1, image2 = images(seed=7)
    with torch.no_grad():
        expected = model.eval()(image1, image2, iters=1, test_mode=True)
        assert torch.equal(fresh.eval()(image1, image2, iters=1, test_mode=True), expected)


def test_load_checkpoint_strips_dataparallel_prefix(tmp_path):
    source = RTIGEV()
    state = deterministic_state(source.state_dict())
    path = tmp_path / "rt.pth"
    torch.save(OrderedDict(("module." + k, v) for k, v in state.items()), path)  # as nn.DataParallel saves
    target = RTIGEV()
    report = load_checkpoint(target, path)
    assert report.ok and report.stripped_prefix == "module." and report.loaded == len(state)
    assert all(torch.equal(target.state_dict()[k], v) for k, v in state.items())

    wrapped = nn.DataParallel(RTIGEV())  # a wrapped model, a nested checkpoint
    assert load_checkpoint(wrapped, {"state_dict": state}).stripped_prefix == ""
    assert torch.equal(wrapped.module.state_dict()["classifier.weight"], state["classifier.weight"])
    assert igevpp.load_checkpoint is load_checkpoint


def test_load_checkpoint_reports_mismatches():
    model = RTIGEV()
    state = OrderedDict(model.state_dict())
    del state["classifier.weight"]
    state["extra.weight"] = torch.zeros(3)
    state["desc.weight"] = torch.zeros(96, 96, 3, 3)
    before = model.state_dict()["desc.bias"].clone()
    with pytest.raises(CheckpointMismatchError) as error:
        load_checkpoint(model, state)
    message = str(error.value)
    assert "classifier.weight" in message and "extra.weight" in message
    assert "desc.weight: (96, 96, 3, 3) vs (96, 96, 1, 1)" in message
    assert error.value.report.missing == ["classifier.weight"]
    assert torch.equal(model.state_dict()["desc.bias"], before)  # nothing loaded on a strict failure

    state["desc.bias"] = torch.ones(96)
    report = load_checkpoint(model, state, strict=False)
    assert not report.ok and report.unexpected == ["extra.weight"]
    assert [m[0] for m in report.mismatched] == ["desc.weight"]
    assert torch.equal(model.state_dict()["desc.bias"], torch.ones(96))
    with pytest.raises(CheckpointMismatchError):
        load_checkpoint(IGEVPlusPlus(), model.state_dict())  # RT-IGEV weights into IGEV++


def test_lean_sequences_give_the_official_values_bitwise():
    """The native network's memory-lean GRU and context-trunk sequences compute the same values as the
    official sequences, with and without autograd (only what stays alive or is saved differs; the lean
    GRU's gradients: tests/test_lean_training.py)."""
    torch.manual_seed(0)
    gru = ConvGRU(8, 12)
    h, a, b = torch.randn(2, 8, 5, 7), torch.randn(2, 7, 5, 7), torch.randn(2, 5, 5, 7)
    context = [torch.randn(2, 8, 5, 7) for _ in range(3)]
    with torch.no_grad():
        assert torch.equal(gru(h, context, a, b, lean=True), gru(h, context, a, b))
    h.requires_grad_()
    official, lean = gru(h, context, a, b), gru(h, context, a, b, lean=True)
    assert torch.equal(lean, official)
    encoder = MultiBasicEncoder(output_dim=[(8, 8, 8)], downsample=2).eval()
    image = torch.randn(1, 3, 32, 48)
    with torch.no_grad():
        for lean, official in zip(encoder(image, lean=True), encoder(image)):
            assert all(torch.equal(x, y) for x, y in zip(lean, official))


@pytest.mark.parametrize("downsample, height, band_rows", [(2, 45, 7), (2, 64, 1), (2, 33, 20), (3, 64, 5), (3, 45, 3)])
def test_banded_context_stem_gives_the_official_values(downsample, height, band_rows):
    """Lean inference runs the context trunk's stem and layer1 in bands of rows (each band from an image
    slice with a margin): every output equals the official one-piece trunk's, and no convolution of that
    stage sees more than a band and its margins."""
    torch.manual_seed(0)
    encoder = MultiBasicEncoder(output_dim=[(8, 8, 8), (8, 8, 8)], downsample=downsample)
    for m in encoder.modules():  # non-trivial running statistics: the eval-mode norms are affine maps
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    encoder.eval()
    image = torch.randn(2, 3, height, 40)
    stem_rows = encoder.stem_size(height)
    encoder.band_bytes = band_rows * 2 * 64 * encoder.stem_size(40) * 4  # band_rows rows of [2, 64, ., W'] fp32
    assert encoder.band_rows(image) == band_rows
    seen = []
    hooks = [m.register_forward_hook(lambda m, i, o: seen.append(o.shape[2]))
             for m in (encoder.conv1, *encoder.layer1.modules()) if isinstance(m, nn.Conv2d)]
    with torch.no_grad():
        banded = encoder(image, lean=True)
        for h in hooks:
            h.remove()
        official = encoder(image)
    margin = -(-3 // encoder.conv1.stride[0]) + 4  # the stem's 3 rows of padding, layer1's four 3x3 convs
    assert max(seen) <= min(band_rows + 2 * margin, stem_rows)
    assert len(seen) == 5 * -(-stem_rows // band_rows)
    for lean, ref in zip(banded, official):
        for x, y in zip(lean, ref):
            assert torch.equal(x, y), (x - y).abs().max()


def test_context_stem_is_banded_only_where_rows_are_independent():
    """Banding needs pointwise norms and no autograd: group and instance norms, train-mode batch norm
    (batch statistics over all rows), autograd and an empty batch run the trunk in one piece."""
    image = torch.randn(1, 3, 64, 48)
    for norm_fn, train in (("group", False), ("instance", False), ("batch", True)):
        encoder = MultiBasicEncoder(output_dim=[(8, 8, 8)], norm_fn=norm_fn, downsample=2).train(train)
        encoder.band_bytes = 1
        assert encoder.band_rows(image) == 0
    encoder = MultiBasicEncoder(output_dim=[(8, 8, 8)], norm_fn="none", downsample=2).eval()
    encoder.band_bytes = 1
    assert encoder.band_rows(image) == 1
    assert encoder.band_rows(image[:0]) == 0  # an empty batch: nothing to band
    calls = []
    encoder.conv1.register_forward_hook(lambda m, i, o: calls.append(o.shape[2]))
    encoder(image, lean=True)  # with autograd: one piece
    assert calls == [64]
    assert MultiBasicEncoder(output_dim=[(8, 8, 8)], downsample=2).eval().band_rows(image) == 0  # within band_bytes


def test_lean_inference_gives_the_official_sequence_bitwise():
    """Native IGEV++ inference without autograd (the lean path: stem recomputed, inputs freed early, GRU
    steps in place, the context stem in bands where the image is large) returns exactly what the same
    network returns with autograd on (official sequences)."""
    torch.manual_seed(0)
    model = IGEVPlusPlus(backend="native").eval()
    left, right = (torch.rand(1, 3, 64, 96) * 255 for _ in range(2))
    with torch.no_grad():
        lean = model(left, right, iters=3, test_mode=True)
        model.cnet.band_bytes = 1  # the context stem in bands of one row, as at large images
        banded = model(left, right, iters=3, test_mode=True)
    with torch.enable_grad():
        official = model(left, right, iters=3, test_mode=True)
    assert torch.equal(lean, official.detach())
    assert torch.equal(banded, official.detach())
