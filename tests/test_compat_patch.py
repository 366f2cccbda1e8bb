"""igev_ext.compat.patch on stand-ins for the official modules.

The stand-ins are modules made here with the official names and signatures (IGEV++'s ``core/submodule.py``,
``core/geometry.py`` and ``core/igev_stereo.py``, RT-IGEV's ``core_rt/geometry.py``, IGEV-Stereo's
``core/submodule.py``, ``core/geometry.py`` and ``core/igev_stereo.py``), their functions and classes
written from the formulas below in plain torch (not the official code). Each network module also has a
``pipeline`` that calls the names through its globals, as the official forwards do. Formulas (float64):

- correlation volume: ``V[b, g, d, h, w] = mean_{c in g} L[b, c, h, w] * R[b, c, h, w - d]``, 0 for ``w < d``;
- pyramid level ``l``: mean of ``2**l`` neighbouring bins (trailing odd bins dropped), level by level;
- lookup of a line ``v[0..D-1]`` at ``x``: ``(1 - f) v[i] + f v[i + 1]``, ``i = floor(x)``, ``f = x - i``,
  ``v`` zero outside; taps ``x + t``, ``t = -r..r``, channel ``(l*C + c)*(2r+1) + t + r``;
- volumes are read at ``disp * scale / 2**l``, the correlation ``corr[w1, w2] = sum_c L[c, w1] R[c, w2]``
  at ``w2 = w1 / 2**l - disp / 2**l``;
- convex upsampling by 4: ``out[y, x] = sum_k W[k, y, x] * D[y//4 + k//3 - 1, x//4 + k%3 - 1]``, ``D`` zero
  outside.

The encodings return float32 for every input dtype, as the official ones end in ``.float()``.
"""

import types

import pytest
import torch

import igev_ext.compat
from igev_ext.compat import igev_stereo

FORMULAS = '''
import torch
import torch.nn.functional as F


def build_gwc_volume(refimg_fea, targetimg_fea, maxdisp, num_groups):
    b, c, h, w = refimg_fea.shape
    shifted = torch.stack([F.pad(targetimg_fea, (d, 0))[..., :w] for d in range(maxdisp)], dim=2)
    product = refimg_fea[:, :, None] * shifted
    return product.reshape(b, num_groups, c // num_groups, maxdisp, h, w).mean(dim=2)


def _neighbours(disp_low):
    padded = F.pad(disp_low[:, 0], (1, 1, 1, 1))
    h, w = disp_low.shape[-2:]
    return torch.stack([padded[:, k // 3:k // 3 + h, k % 3:k % 3 + w] for k in range(9)], dim=1)


def _convex(disp_low, up_weights):
    near = _neighbours(disp_low).repeat_interleave(4, dim=2).repeat_interleave(4, dim=3)
    return (near * up_weights).sum(dim=1)


def _levels(lines, count):
    """lines [..., D] and their pair-mean halvings."""
    out = [lines]
    for _ in range(count - 1):
        top = out[-1]
        top = top[..., :top.shape[-1] // 2 * 2]
        out.append(top.reshape(*top.shape[:-1], -1, 2).mean(dim=-1))
    return out


def _read(lines, x, radius):
    """lines [B, C, H, W, D] read at x [B, H, W] + taps -> [B, C*(2r+1), H, W]."""
    size = lines.shape[-1]
    taps = torch.arange(-radius, radius + 1, dtype=x.dtype)
    pos = x[:, None, :, :, None] + taps
    base = torch.floor(pos)
    out = 0
    for index, weight in ((base, base + 1 - pos), (base + 1, pos - base)):
        inside = (index >= 0) & (index <= size - 1)
        gathered = torch.gather(lines, -1, index.clamp(0, size - 1).long().expand(*lines.shape[:-1], -1))
        out = out + gathered * (weight * inside)
    b, c, h, w, t = out.shape
    return out.permute(0, 1, 4, 2, 3).reshape(b, c * t, h, w)


def _volume_lookup(volume, disp, scale, levels, radius):
    lines = volume.permute(0, 1, 3, 4, 2)
    return torch.cat([_read(line, disp[:, 0] * scale / 2 ** l, radius) for l, line in
                      enumerate(_levels(lines, levels))], dim=1)


def _corr(left, right):
    """The official encodings' static corr: [B, H, W1, 1, W2]."""
    return torch.einsum("bchv,bchu->bhvu", left, right)[:, :, :, None]


def _corr_lookup(corr, disp, coords, levels, radius):
    lines = corr.permute(0, 3, 1, 2, 4)
    x = coords[..., 0]
    return torch.cat([_read(line, x / 2 ** l - disp[:, 0] / 2 ** l, radius) for l, line in
                      enumerate(_levels(lines, levels))], dim=1)
'''

IGEVPP_SUBMODULE = FORMULAS + '''

def disparity_regression(prob, maxdisp, interval):
    values = torch.arange(0, maxdisp, interval, dtype=prob.dtype)
    return (prob * values.view(1, -1, 1, 1)).sum(1, keepdim=True)


def context_upsample(disp_low, up_weights):
    return _convex(disp_low, up_weights)[:, None]
'''

IGEVPP_GEOMETRY = FORMULAS + '''

class Combined_Geo_Encoding_Volume:
    def __init__(self, geo_volume0, geo_volume1, geo_volume2, init_fmap1, init_fmap2, radius=4, num_levels=2):
        self.volumes, self.radius, self.num_levels = (geo_volume0, geo_volume1, geo_volume2), radius, num_levels
        self.init_corr = Combined_Geo_Encoding_Volume.corr(init_fmap1, init_fmap2)  # by its global name

    corr = staticmethod(_corr)

    def __call__(self, disp, coords):
        v0, v1, v2 = self.volumes
        return (_volume_lookup(v0, disp, 1.0, self.num_levels, self.radius).float(),
                _volume_lookup(v1, disp, 0.5, 1, self.radius).float(),
                _volume_lookup(v2, disp, 0.25, 1, self.radius).float(),
                _corr_lookup(self.init_corr, disp, coords, self.num_levels, self.radius).float())
'''

RTIGEV_GEOMETRY = FORMULAS + '''

class Geo_Encoding_Volume:
    def __init__(self, geo_volume, num_levels=2, radius=4):
        self.volume, self.num_levels, self.radius = geo_volume, num_levels, radius

    def __call__(self, disp):
        return _volume_lookup(self.volume, disp, 1.0, self.num_levels, self.radius).float()
'''

STEREO_SUBMODULE = FORMULAS + '''

def disparity_regression(x, maxdisp):
    return (x * torch.arange(0, maxdisp, dtype=x.dtype).view(1, -1, 1, 1)).sum(1, keepdim=True)


def context_upsample(disp_low, up_weights):
    return _convex(disp_low, up_weights)
'''

STEREO_GEOMETRY = FORMULAS + '''

class Combined_Geo_Encoding_Volume:
    def __init__(self, init_fmap1, init_fmap2, geo_volume, num_levels=2, radius=4):
        self.volume, self.num_levels, self.radius = geo_volume, num_levels, radius
        self.init_corr = Combined_Geo_Encoding_Volume.corr(init_fmap1, init_fmap2)  # by its global name

    corr = staticmethod(_corr)

    def __call__(self, disp, coords):
        t = 2 * self.radius + 1
        geo = _volume_lookup(self.volume, disp, 1.0, self.num_levels, self.radius)
        corr = _corr_lookup(self.init_corr, disp, coords, self.num_levels, self.radius)
        c = geo.shape[1] // self.num_levels
        return torch.cat([part for l in range(self.num_levels) for part in (geo[:, l * c:(l + 1) * c],
                                                                            corr[:, l * t:(l + 1) * t])], dim=1).float()
'''

# The networks' modules: the names star-imported from submodule.py and the encoding, called through the
# module's globals (as the official forwards call them).
IGEVPP_NETWORK = IGEVPP_SUBMODULE + IGEVPP_GEOMETRY + '''

def pipeline(left, right, disp, coords, disp_low, up_weights):
    volume = build_gwc_volume(left, right, 12, 4)
    geometry = Combined_Geo_Encoding_Volume(volume, volume * 0.5, volume * 2.0, left, right)
    return [volume, *geometry(disp, coords), context_upsample(disp_low, up_weights)]
'''

RTIGEV_NETWORK = IGEVPP_SUBMODULE + RTIGEV_GEOMETRY + '''

def pipeline(left, right, disp, coords, disp_low, up_weights):
    volume = build_gwc_volume(left, right, 12, 4)
    return [volume, Geo_Encoding_Volume(volume)(disp), context_upsample(disp_low, up_weights)]
'''

STEREO_NETWORK = STEREO_SUBMODULE + STEREO_GEOMETRY + '''

def pipeline(left, right, disp, coords, disp_low, up_weights):
    volume = build_gwc_volume(left, right, 12, 4)
    geometry = Combined_Geo_Encoding_Volume(left, right, volume, radius=4, num_levels=2)
    return [volume, geometry(disp, coords), context_upsample(disp_low, up_weights).unsqueeze(1)]
'''


def make_module(name, source):
    module = types.ModuleType(name)
    exec(compile(source, name, "exec"), module.__dict__)
    return module


def official_checkouts():
    """``{network: [its modules]}``, the network's own module (with ``pipeline``) first."""
    return {
        "igev++": [make_module("core.igev_stereo", IGEVPP_NETWORK), make_module("core.submodule", IGEVPP_SUBMODULE),
                   make_module("core.geometry", IGEVPP_GEOMETRY)],
        "rt-igev": [make_module("core_rt.rt_igev_stereo", RTIGEV_NETWORK),
                    make_module("core_rt.submodule", IGEVPP_SUBMODULE),
                    make_module("core_rt.geometry", RTIGEV_GEOMETRY)],
        "igev-stereo": [make_module("igev_stereo", STEREO_NETWORK), make_module("core.submodule", STEREO_SUBMODULE),
                        make_module("core.geometry", STEREO_GEOMETRY)],
    }


def inputs(seed=0):
    """Features, a disparity, the pixel coordinates and upsampling inputs (float64), the differentiated
    ones requiring grad; the disparity does not (the official networks pass it detached)."""
    generator = torch.Generator().manual_seed(seed)
    left, right = (torch.randn(2, 8, 3, 10, generator=generator, dtype=torch.float64).requires_grad_()
                   for _ in range(2))
    disp = torch.rand(2, 1, 3, 10, generator=generator, dtype=torch.float64) * 9
    coords = torch.arange(10, dtype=torch.float64).reshape(1, 1, 10, 1).repeat(2, 3, 1, 1)
    disp_low = (torch.rand(2, 1, 3, 5, generator=generator, dtype=torch.float64) * 20).requires_grad_()
    up_weights = torch.softmax(torch.randn(2, 9, 12, 20, generator=generator, dtype=torch.float64), 1).requires_grad_()
    return left, right, disp, coords, disp_low, up_weights


def run(module, seed=0):
    """``module.pipeline``'s outputs and the gradients of a weighted sum of them with respect to the
    features and the upsampling inputs."""
    left, right, disp, coords, disp_low, up_weights = inputs(seed)
    outputs = module.pipeline(left, right, disp, coords, disp_low, up_weights)
    generator = torch.Generator().manual_seed(seed + 1)
    loss = sum((torch.randn(o.shape, generator=generator, dtype=o.dtype) * o).sum() for o in outputs)
    grads = torch.autograd.grad(loss, (left, right, disp_low, up_weights))
    return [o.detach() for o in outputs], list(grads)


def assert_close_all(actual, expected):
    assert len(actual) == len(expected)
    for a, e in zip(actual, expected):
        assert a.shape == e.shape and a.dtype == e.dtype
        torch.testing.assert_close(a, e, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("network", ["igev++", "rt-igev", "igev-stereo"])
def test_patch_gives_the_same_outputs_and_gradients_and_undo_restores(network):
    modules = official_checkouts()[network]
    originals = [dict(vars(module)) for module in modules]
    before_outputs, before_grads = run(modules[0])

    undo = igev_ext.compat.patch(*modules)
    stereo = network == "igev-stereo"
    expected = {"build_gwc_volume": igev_ext.compat.build_gwc_volume,
                "context_upsample": igev_stereo.context_upsample if stereo else igev_ext.compat.context_upsample,
                "Combined_Geo_Encoding_Volume": (igev_stereo.Combined_Geo_Encoding_Volume if stereo
                                                 else igev_ext.compat.Combined_Geo_Encoding_Volume),
                "Geo_Encoding_Volume": igev_ext.compat.Geo_Encoding_Volume}
    for module, original in zip(modules, originals):
        changed = {name for name, value in vars(module).items() if value is not original[name]}
        assert changed == set(expected) & set(original), module.__name__  # only the drop-ins' names
        assert all(getattr(module, name) is expected[name] for name in changed), module.__name__
    assert undo.replaced == [(m.__name__, n) for m, o in zip(modules, originals) for n in expected if n in o]
    after_outputs, after_grads = run(modules[0])
    assert_close_all(after_outputs, before_outputs)
    assert_close_all(after_grads, before_grads)

    undo()
    for module, original in zip(modules, originals):
        assert vars(module) == original  # every name bound to its original object again
    undo()  # a second call changes nothing
    restored_outputs, restored_grads = run(modules[0])
    assert all(torch.equal(a, b) for a, b in zip(restored_outputs + restored_grads, before_outputs + before_grads))


@pytest.mark.parametrize("network", ["igev++", "igev-stereo"])
def test_an_official_encoding_left_in_place_still_finds_its_corr(network):
    """Patching the geometry module alone rebinds its global name, through which the official class left in the
    network module (``from core.geometry import ...``) calls its static ``corr``: the drop-in has it too."""
    network_module, _, geometry = official_checkouts()[network]
    network_module.Combined_Geo_Encoding_Volume = geometry.Combined_Geo_Encoding_Volume
    before_outputs, before_grads = run(network_module)
    with igev_ext.compat.patch(geometry):
        after_outputs, after_grads = run(network_module)
    assert_close_all(after_outputs, before_outputs)
    assert_close_all(after_grads, before_grads)


def test_undos_in_any_order_restore_the_originals():
    """A script that star-imports another patches its module twice (IGEV-Stereo's train_stereo.py imports
    evaluate_stereo.py): the second patch saves the official objects, not the first one's drop-ins."""
    module = official_checkouts()["igev++"][1]
    original = dict(vars(module))
    first, second = igev_ext.compat.patch(module), igev_ext.compat.patch(module)
    assert module.context_upsample is igev_ext.compat.context_upsample
    first()
    assert module.context_upsample is igev_ext.compat.context_upsample  # the second patch is live still
    second()
    assert vars(module) == original
    with igev_ext.compat.patch(module):
        with igev_ext.compat.patch(module):
            pass
        assert module.context_upsample is igev_ext.compat.context_upsample  # the outer block's
    assert vars(module) == original


def test_igev_stereo_upsampling_promotes_mixed_dtypes_as_the_official():
    """IGEV-Stereo's forward upsamples ``init_disp * 4`` with ``spx_pred.float()``: under autocast a bf16 disparity
    meets fp32 weights, which the official's product promotes."""
    generator = torch.Generator().manual_seed(0)
    disp_low = torch.rand(2, 1, 3, 5, generator=generator) * 20
    up_weights = torch.softmax(torch.randn(2, 9, 12, 20, generator=generator), 1)
    stand_in = make_module("core.submodule", STEREO_SUBMODULE).context_upsample
    for low, weights in ((disp_low.bfloat16(), up_weights), (disp_low, up_weights.double())):
        out = igev_stereo.context_upsample(low, weights)
        expected = stand_in(low.to(torch.promote_types(low.dtype, weights.dtype)), weights)
        assert out.dtype == expected.dtype == torch.promote_types(low.dtype, weights.dtype)
        torch.testing.assert_close(out, expected)


def test_patch_as_a_context_manager_and_explicit_network():
    module = official_checkouts()["igev-stereo"][1]  # IGEV-Stereo's submodule.py
    original = module.context_upsample
    with igev_ext.compat.patch(module, network="igev-stereo") as patched:
        assert module.context_upsample is igev_stereo.context_upsample
        assert patched.replaced == [("core.submodule", "build_gwc_volume"), ("core.submodule", "context_upsample")]
    assert module.context_upsample is original


def test_patch_tells_the_network_by_signature():
    from igev_ext.compat.patching import network_of

    checkouts = official_checkouts()
    assert [network_of(m) for m in checkouts["igev++"]] == ["igev++"] * 3
    assert [network_of(m) for m in checkouts["igev-stereo"]] == ["igev-stereo"] * 3
    assert [network_of(m) for m in checkouts["rt-igev"]] == ["igev++", "igev++", None]  # RT-IGEV: IGEV++'s drop-ins
    only_upsampling = make_module("custom", IGEVPP_SUBMODULE)
    del only_upsampling.disparity_regression
    assert network_of(only_upsampling) is None


def test_patch_refusals_name_the_module_and_change_nothing():
    checkouts = official_checkouts()
    with pytest.raises(ValueError, match="give at least one official module"):
        igev_ext.compat.patch()
    with pytest.raises(TypeError, match=r"modules\[1\] must be a module, got str"):
        igev_ext.compat.patch(checkouts["igev++"][1], "core.geometry")
    with pytest.raises(ValueError, match="module core.utils has none of build_gwc_volume, context_upsample, "
                                         "Combined_Geo_Encoding_Volume, Geo_Encoding_Volume"):
        igev_ext.compat.patch(checkouts["igev++"][1], make_module("core.utils", FORMULAS.replace(
            "def build_gwc_volume", "def unrelated")))
    with pytest.raises(ValueError, match="network must be one of"):
        igev_ext.compat.patch(checkouts["igev++"][1], network="raft")
    only_upsampling = make_module("custom", IGEVPP_SUBMODULE)
    del only_upsampling.disparity_regression
    with pytest.raises(ValueError, match="cannot tell which official network module custom belongs to"):
        igev_ext.compat.patch(only_upsampling)
    with pytest.raises(ValueError, match=r"module core.submodule is igev\+\+'s by its signatures "
                                         r"\(disparity_regression takes \('prob', 'maxdisp', 'interval'\)\), "
                                         r"network='igev-stereo' says"):
        igev_ext.compat.patch(checkouts["igev++"][1], network="igev-stereo")
    # an object whose parameters differ from its drop-in's: nothing is patched, the module before it neither
    submodule = checkouts["igev++"][1]
    renamed = make_module("core.custom", IGEVPP_SUBMODULE.replace(
        "def context_upsample(disp_low, up_weights):\n    return _convex(disp_low, up_weights)",
        "def context_upsample(disp, weights):\n    return _convex(disp, weights)"))
    before = [dict(vars(submodule)), dict(vars(renamed))]
    with pytest.raises(ValueError, match=r"core.custom.context_upsample takes \('disp', 'weights'\), the igev\+\+ "
                                         r"drop-in .*takes \('disp_low', 'up_weights'\)"):
        igev_ext.compat.patch(submodule, renamed)
    assert [dict(vars(submodule)), dict(vars(renamed))] == before
