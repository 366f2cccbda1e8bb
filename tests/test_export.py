"""ONNX export (igevpp.export): the export formulations of the ops against their references, and
onnxruntime on exported graphs (random weights, small images, 1-2 iterations) against the PyTorch
networks: IGEV++ at a fixed size, RT-IGEV with dynamic height and width (through ``main``, run at
three sizes). The export tests need onnx, onnxscript and onnxruntime and skip without them."""

import importlib.util

import pytest
import torch
from torch.fx.experimental.proxy_tensor import make_fx

import igev_ext
from igev_ext import reference
from igev_ext._registry import OPS
from igev_ext.export import Formulations
from igevpp import export
from igevpp.demo import build_model
from igevpp.models import IGEVPlusPlus, RTIGEV

MISSING = [name for name in ("onnx", "onnxscript", "onnxruntime") if importlib.util.find_spec(name) is None]
needs_onnx = pytest.mark.skipif(bool(MISSING), reason=f"ONNX export needs {', '.join(MISSING)} "
                                                      f"(pip install onnx onnxscript onnxruntime)")
needs_native = pytest.mark.skipif(igev_ext.backend().active != "native",
                                  reason="export traces the compiled igev_ext ops")
RELATIVE = 1e-3  # the bound on onnxruntime against PyTorch, relative to the largest disparity


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("width", [5, 21, 60])  # below, around and above the bin count
def test_volume_formulations_match_the_reference(generator, dtype, width):
    left, right = (torch.randn(2, 16, 3, width, generator=generator, dtype=dtype) for _ in range(2))
    weight = torch.randn(8, 4, 3, generator=generator, dtype=dtype)
    for bins in (3, 8, 24, 27):  # within one chunk, one chunk, three, a partial last chunk
        volume = OPS["gwc_volume"].export(left, right, bins, 4)
        assert volume.dtype == dtype and volume.shape == (2, 4, bins, 3, width)
        torch.testing.assert_close(volume, reference.gwc_volume(left, right, bins, 4), rtol=0, atol=0)
    torch.testing.assert_close(OPS["patch_volume"].export(left, right, weight, 24, 4),
                               reference.patch_volume(left, right, weight, 24, 4))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_lookup_formulations_match_the_reference(generator, dtype):
    batch, height, width = 2, 3, 19
    volumes = [torch.randn(batch, 8, bins, height, width, generator=generator, dtype=dtype) for bins in (12, 9, 24)]
    # Disparities past both ends of every line, and exact bins (whole numbers, the last bin).
    disp = torch.rand(batch, 1, height, width, generator=generator, dtype=dtype) * 40 - 8
    disp[0, 0, 0, :4] = torch.tensor([0.0, 3.0, 11.0, -1.0], dtype=dtype)
    scales, levels = (1.0, 0.5, 0.25), (2, 3, 1)
    tolerance = dict(rtol=0, atol=1e-5 if dtype == torch.float32 else 1e-12)
    for actual, expected in zip(OPS["geo_volume_lookup"].export(volumes, disp, scales, levels, 4),
                                reference.geo_volume_lookup(volumes, disp, scales, levels, 4)):
        assert actual.dtype == dtype
        torch.testing.assert_close(actual, expected, **tolerance)

    left, right = (torch.randn(batch, 16, height, width, generator=generator, dtype=dtype) for _ in range(2))
    corr = reference.all_pairs_correlation(left, right)
    scale = corr.abs().max().item()
    torch.testing.assert_close(OPS["corr_lookup"].export(corr, disp, 2, 4) / scale,
                               reference.corr_lookup(corr, disp, 2, 4) / scale, **tolerance)
    torch.testing.assert_close(OPS["feature_corr_lookup"].export(left, right, disp, 2, 4) / scale,
                               reference.feature_corr_lookup(left, right, disp, 2, 4) / scale, **tolerance)
    outputs = OPS["geometry_lookup"].export(volumes[:1], disp, (1.0,), (2,), 4, corr, None, None, 2)
    assert [o.shape[1] for o in outputs] == [2 * 8 * 9, 2 * 9]

    disp_low = torch.randn(batch, 1, height, width, generator=generator, dtype=dtype)
    weights = torch.rand(batch, 9, 4 * height, 4 * width, generator=generator, dtype=dtype)
    torch.testing.assert_close(OPS["context_upsample"].export(disp_low, weights),
                               reference.context_upsample(disp_low, weights), rtol=0, atol=0)


@needs_native
def test_formulations_replace_the_ops_while_active(generator):
    left, right = (torch.randn(1, 8, 2, 12, generator=generator) for _ in range(2))
    with Formulations():
        traced = make_fx(lambda a, b: igev_ext.gwc_volume(a, b, 10, 4))(left, right)
    targets = {str(node.target) for node in traced.graph.nodes if node.op == "call_function"}
    assert not any(target.startswith("igev_ext.") for target in targets), targets
    torch.testing.assert_close(traced(left, right), reference.gwc_volume(left, right, 10, 4))


@pytest.mark.parametrize("change, message", [
    (dict(height=100), "height must be a positive multiple of 32"),
    (dict(width=0), "width must be a positive multiple of 32"),
    (dict(height=32, dynamic=True), "at least 64 with dynamic=True"),
    (dict(iters=0), "iters must be an int >= 1"),
    (dict(opset=17), "opset must be an int in 18..23"),
])
def test_export_rejects_bad_arguments(tmp_path, change, message):
    arguments = dict(height=64, width=128, iters=1, dynamic=False, opset=18) | change
    with pytest.raises(ValueError, match=message):
        export.export_onnx(RTIGEV(), str(tmp_path / "m.onnx"), **arguments)


def test_export_rejects_mixed_precision_and_other_modules(tmp_path):
    with pytest.raises(ValueError, match="mixed_precision=True"):
        export.export_onnx(RTIGEV(mixed_precision=True), str(tmp_path / "m.onnx"), 64, 128, 1)
    with pytest.raises(TypeError, match=r"model must be an igevpp.models network \(IGEVPlusPlus, RTIGEV, IGEVStereo\)"):
        export.export_onnx(torch.nn.Conv2d(3, 3, 1), str(tmp_path / "m.onnx"), 64, 128, 1)


def assert_standard_graph(path, height, width):
    """A valid ONNX file of standard operators (no custom domain, no GridSample, no control flow) with
    the expected input and output shapes."""
    import onnx

    model = onnx.load(path)
    onnx.checker.check_model(model, full_check=True)
    ops, domains = {node.op_type for node in model.graph.node}, {node.domain for node in model.graph.node}
    assert domains <= {""} and {o.domain: o.version for o in model.opset_import}[""] == export.DEFAULT_OPSET
    assert not ops & {"GridSample", "Loop", "If", "Scan"}, ops
    shapes = {value.name: [d.dim_param or d.dim_value for d in value.type.tensor_type.shape.dim]
              for value in list(model.graph.input) + list(model.graph.output)}
    assert shapes == {"left": [1, 3, height, width], "right": [1, 3, height, width],
                      "disparity": [1, 1, height, width]}


@needs_onnx
@needs_native
def test_igevpp_fixed_size_export_matches_pytorch(tmp_path):
    torch.manual_seed(0)
    model = IGEVPlusPlus(backend="reference").eval()  # either backend exports; the model is left as it is
    path = export.export_onnx(model, str(tmp_path / "igevpp.onnx"), 64, 128, iters=1)
    assert model.backend == "reference"
    assert_standard_graph(path, 64, 128)
    left, right = export.example_pair(64, 128, seed=1)
    result = export.compare(path, model, left, right, iters=1)
    assert result["max_rel"] < RELATIVE, result


@needs_onnx
@needs_native
def test_rtigev_dynamic_export_command_runs_at_other_sizes(tmp_path, capsys):
    path = str(tmp_path / "rt_dynamic.onnx")
    assert export.main(64, 128, model="rt-igev", iters=2, out=path, dynamic=True, verify=True) == 0
    printed = capsys.readouterr().out
    assert "weights: RANDOM" in printed and "opset 18" in printed and "onnxruntime vs PyTorch" in printed
    assert_standard_graph(path, "height", "width")
    model = build_model("rt-igev", "native", None, torch.device("cpu"), "float32", log=lambda line: None)
    for height, width, seed in ((96, 224, 2), (128, 64, 3)):  # main checked 64x128; W / 4 < RT-IGEV's 48 bins last
        left, right = export.example_pair(height, width, seed=seed)
        result = export.compare(path, model, left, right, iters=2)
        assert result["max_rel"] < RELATIVE, (height, width, result)


@needs_onnx
@needs_native
def test_igev_stereo_export_command_matches_pytorch(tmp_path, capsys):
    """--model igev-stereo: a graph of standard operators (its combined volume-and-correlation lookup
    included) that onnxruntime runs to the PyTorch disparity."""
    path = str(tmp_path / "igev_stereo.onnx")
    assert export.main(64, 128, model="igev-stereo", iters=2, out=path, verify=True) == 0
    assert "igev export: igev-stereo, iters 2" in capsys.readouterr().out
    assert_standard_graph(path, 64, 128)
