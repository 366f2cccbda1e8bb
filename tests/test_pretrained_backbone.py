"""igevpp.load_pretrained_backbone: timm ``mobilenetv2_100`` weights into the networks' MobileNetV2.

The oracle is timm itself. ``tests/data/timm_mobilenetv2_100.pt`` was made with timm 0.5.4 (see its
``about``): the state-dict layouts (name, shape, dtype) of ``timm.create_model('mobilenetv2_100')`` and
of its ``features_only`` model, and timm's feature maps on a small image with every tensor set by
:func:`test_models.deterministic_state` from its timm name, so a tensor loaded into the wrong place
changes the maps. timm is not needed here (it needs torchvision, and the registry's torchvision for
torch 2.13 is a CUDA build that does not import with the CPU torch); nor are ImageNet weights, which
would be 14 MB of test data.
"""

import os
import sys
import zlib
from collections import OrderedDict

import pytest
import torch
from torch import nn

import igevpp
from igevpp import CheckpointMismatchError, load_pretrained_backbone, pretrained_backbone_source
from igevpp.models import IGEVPlusPlus, IGEVStereo, MobileNetV2, RTIGEV

from test_models import deterministic_state

FIXTURE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "timm_mobilenetv2_100.pt")
NETWORKS = {"igev++": IGEVPlusPlus, "rt-igev": RTIGEV, "igev-stereo": IGEVStereo}
DECODER = ("deconv32_16.", "deconv16_8.", "deconv8_4.", "conv4.")  # Feature's modules that are not timm's
UNUSED = ("conv_head.", "bn2.", "classifier.", "blocks.6.")  # timm's, after the stages the networks build

try:
    import safetensors.torch
except ImportError:
    safetensors = None
needs_safetensors = pytest.mark.skipif(safetensors is None,
                                       reason="needs safetensors (pip install igev_ext[safetensors])")


@pytest.fixture(scope="module")
def timm_fixture():
    return torch.load(FIXTURE, weights_only=True)


def layout(state):
    return [[key, list(t.shape)] + ([str(t.dtype).replace("torch.", "")] if t.dtype != torch.float32 else [])
            for key, t in state.items()]


def timm_state(fixture, kind="full"):
    """timm's state dict of ``kind`` with the fixture's values; ``num_batches_tracked`` distinct per module
    (they do not change eval outputs, so only the copy shows them)."""
    zeros = OrderedDict((entry[0], torch.zeros(entry[1], dtype=getattr(torch, entry[2]) if len(entry) > 2 else
                                               torch.float32)) for entry in fixture[kind])
    state = deterministic_state(zeros)
    for key in state:
        if key.endswith("num_batches_tracked"):
            state[key] = torch.tensor(zlib.crc32(key.encode()) % 10007, dtype=torch.int64)
    return state


def backbone_state(model):
    """The backbone entries of ``model.feature.state_dict()``, in its order."""
    return [(k, v) for k, v in model.feature.state_dict().items() if not k.startswith(DECODER)]


def max_rel(actual, expected):
    return ((actual.double() - expected.double()).abs().max() / expected.double().abs().max()).item()


def assert_timm_features(model, fixture):
    """Eval-mode backbone maps against timm's (bitwise equal on the machine that made the fixture, another
    torch version; the bound allows other CPUs' convolution summation orders)."""
    model.eval()
    with torch.no_grad():
        maps = model.feature.backbone(fixture["image"])
    expected = fixture["features"] + [fixture["blocks5"]]
    assert [m.shape for m in maps] == [e.shape for e in expected]
    for got, want in zip(maps, expected):
        assert max_rel(got, want) < 1e-6


@pytest.mark.parametrize("network, kind, container", [
    ("igev++", "full", "state_dict"), ("igev++", "features_only", "pth"), ("rt-igev", "full", "pth"),
    ("rt-igev", "features_only", "state_dict"), ("rt-igev", "full", "dataparallel"), ("igev-stereo", "full", "pth"),
    pytest.param("rt-igev", "full", "safetensors", marks=needs_safetensors)])
def test_timm_weights_give_timm_features(network, kind, container, timm_fixture, tmp_path):
    """``kind``: timm's classifier (``create_model(..., pretrained=True)``) or its features_only model;
    ``container``: the state dict, a torch.save file, a DataParallel state dict into a wrapped model, a
    .safetensors file (whose keys come back sorted by name)."""
    state = timm_state(timm_fixture, kind)
    model = NETWORKS[network]()
    source = state
    if container == "pth":
        source = tmp_path / "mobilenetv2_100.pth"
        torch.save(state, source)
    elif container == "safetensors":
        source = str(tmp_path / "mobilenetv2_100.safetensors")
        safetensors.torch.save_file(state, source)
    elif container == "dataparallel":  # a wrapped model, a state dict as DataParallel saves it
        model, source = nn.DataParallel(model), OrderedDict(("module." + k, v) for k, v in state.items())
    report = load_pretrained_backbone(model, source)
    model = model.module if container == "dataparallel" else model

    used = [(k, v) for k, v in state.items() if not k.startswith(UNUSED)]
    assert sorted(report.ignored) == sorted(k for k in state if k.startswith(UNUSED))
    assert report.loaded == len(used) == 288
    ours = backbone_state(model)
    # every weight and buffer, running statistics and num_batches_tracked too: timm's, in network order
    assert [tuple(v.shape) for _, v in ours] == [tuple(v.shape) for _, v in used]
    assert all(a.dtype == b.dtype and torch.equal(a, b) for (_, a), (_, b) in zip(ours, used))
    assert_timm_features(model, timm_fixture)


def test_mobilenetv2_has_timm_layout_and_is_a_source(timm_fixture):
    """Our MobileNetV2 has the features_only model's state-dict layout and, with its weights, timm's
    maps; as a module it is a source like the timm model."""
    net = MobileNetV2()
    assert layout(net.state_dict()) == timm_fixture["features_only"]
    net.load_state_dict(timm_state(timm_fixture, "features_only"))
    net.eval()
    with torch.no_grad():
        stages = net(timm_fixture["image"])
    for got, want in zip([stages[i] for i in (0, 1, 2, 4, 5)], timm_fixture["features"] + [timm_fixture["blocks5"]]):
        assert max_rel(got, want) < 1e-6
    model = RTIGEV()
    report = load_pretrained_backbone(model, net)
    assert report.loaded == 288 and report.ignored == [k for k in net.state_dict() if k.startswith("blocks.6.")]
    assert report.source == "the MobileNetV2 module"
    assert_timm_features(model, timm_fixture)


def test_mismatches_are_listed_and_nothing_is_loaded(timm_fixture):
    model = RTIGEV()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    state = timm_state(timm_fixture)

    missing = OrderedDict(state)
    del missing["blocks.4.1.bn2.running_var"]
    for key in [k for k in missing if k.startswith("blocks.5.")]:  # a truncated backbone
        del missing[key]
    with pytest.raises(CheckpointMismatchError) as error:
        load_pretrained_backbone(model, missing)
    assert error.value.report.missing[0] == "blocks.4.1.bn2.running_var"
    assert error.value.report.missing[1:] == [k for k in state if k.startswith("blocks.5.")]
    assert "55 missing from the checkpoint" in str(error.value) and "blocks.4.1.bn2.running_var" in str(error.value)

    extra = OrderedDict(state)
    extra["blocks.1.0.se.conv_reduce.weight"] = torch.zeros(8, 96, 1, 1)  # in a block the network holds
    extra["head.fc.weight"] = torch.zeros(10, 1280)
    extra["conv_stem.weight"] = torch.zeros(16, 3, 3, 3)
    with pytest.raises(CheckpointMismatchError) as error:
        load_pretrained_backbone(model, extra)
    assert error.value.report.unexpected == ["blocks.1.0.se.conv_reduce.weight", "head.fc.weight"]
    assert error.value.report.mismatched == [("conv_stem.weight", (16, 3, 3, 3), (32, 3, 3, 3))]
    assert "conv_stem.weight: (16, 3, 3, 3) vs (32, 3, 3, 3)" in str(error.value)

    with pytest.raises(CheckpointMismatchError, match="whole-network checkpoint: load it with igevpp.load_checkpoint"):
        load_pretrained_backbone(model, RTIGEV().state_dict())
    assert all(torch.equal(v, before[k]) for k, v in model.state_dict().items())


def test_argument_errors(timm_fixture, tmp_path):
    state = timm_state(timm_fixture)
    with pytest.raises(TypeError, match="model must have a .feature module"):
        load_pretrained_backbone(nn.Linear(2, 2), state)
    holder = nn.Module()
    holder.feature = nn.Conv2d(3, 8, 3)
    with pytest.raises(TypeError, match="one MobileNetV2 stem .* found 0 stems and 0 blocks"):
        load_pretrained_backbone(holder, state)
    with pytest.raises(TypeError, match="source must be a timm mobilenetv2_100 state dict, the path .* got int"):
        load_pretrained_backbone(RTIGEV(), 3)
    with pytest.raises(FileNotFoundError):
        load_pretrained_backbone(RTIGEV(), tmp_path / "absent.pth")


def test_safetensors_without_the_package_names_the_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "safetensors", None)
    monkeypatch.setitem(sys.modules, "safetensors.torch", None)
    with pytest.raises(ImportError, match=r"needs the safetensors package: pip install igev_ext\[safetensors\]"):
        load_pretrained_backbone(RTIGEV(), str(tmp_path / "mobilenetv2_100.safetensors"))


def test_pretrained_backbone_source(monkeypatch, tmp_path):
    path = tmp_path / "mobilenetv2_100.pth"
    path.write_bytes(b"")
    assert pretrained_backbone_source(str(path)) == str(path)
    with pytest.raises(FileNotFoundError, match=r"spec must be 'timm' or the path .* got '.*absent.pth': no such file"):
        pretrained_backbone_source(str(tmp_path / "absent.pth"))
    monkeypatch.setitem(sys.modules, "timm", None)  # as without timm installed
    with pytest.raises(ImportError, match=r"'timm' needs the timm package .*pip install igev_ext\[timm\]"):
        pretrained_backbone_source("timm")
    assert "--pretrained-backbone timm" in igevpp.RANDOM_BACKBONE_WARNING
