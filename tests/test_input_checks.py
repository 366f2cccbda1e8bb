"""Every input check of every op, as the README's "Input checks" table lists it: the table is the message
table. Each row raises its documented error with exactly the README's message from the public op, from the
reference and (where the call can be written for the schema) from ``torch.ops.igev_ext.<op>``, whose C++
checks (csrc/) word their messages as the Python checks (each op's module igev_ext/ops/<op>.py, on the
primitives of igev_ext/_checks.py) do; all before any kernel runs."""

import os
import re

import pytest
import torch

import igev_ext
from igev_ext import reference

README = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")

L, R = torch.zeros(1, 8, 3, 5), torch.zeros(1, 8, 3, 5)
W2, W4 = torch.zeros(4, 4, 2), torch.zeros(4, 4, 4)
V, D = torch.zeros(1, 4, 12, 3, 5), torch.zeros(1, 1, 3, 5)
CORR = torch.zeros(1, 3, 5, 6)
DL, UW = torch.zeros(1, 1, 3, 5), torch.zeros(1, 9, 12, 20)
F8 = L.to(torch.float8_e4m3fn)
# (op, check as the README names it, call(impl), error, native: torch.ops.igev_ext takes the same call; not for
# arguments its schema cannot bind, such as None for a list or an int past int64)
CHECKS = [
    ("gwc_volume", "left/right rank != 4", lambda m: m.gwc_volume(L[0], R[0], 4, 4), ValueError, True),
    ("gwc_volume", "left/right shapes differ", lambda m: m.gwc_volume(L, R[..., :4], 4, 4), ValueError, True),
    ("gwc_volume", "left/right dtypes differ", lambda m: m.gwc_volume(L, R.double(), 4, 4), TypeError, True),
    ("gwc_volume", "integer features", lambda m: m.gwc_volume(L.long(), R.long(), 4, 4), TypeError, True),
    ("gwc_volume", "float8 features", lambda m: m.gwc_volume(F8, F8, 4, 4), TypeError, True),
    ("gwc_volume", "max_disp < 1", lambda m: m.gwc_volume(L, R, 0, 4), ValueError, True),
    ("gwc_volume", "max_disp past int64", lambda m: m.gwc_volume(L, R, 2**63, 4), ValueError, False),
    ("gwc_volume", "max_disp not an int", lambda m: m.gwc_volume(L, R, 4.0, 4), TypeError, False),
    ("gwc_volume", "output past 2**63 bytes", lambda m: m.gwc_volume(L, R, 2**62, 4), ValueError, True),
    ("gwc_volume", "num_groups < 1", lambda m: m.gwc_volume(L, R, 4, 0), ValueError, True),
    ("gwc_volume", "C % num_groups != 0", lambda m: m.gwc_volume(L, R, 4, 3), ValueError, True),
    ("patch_volume", "weight rank or trailing sizes", lambda m: m.patch_volume(L, R, W2[0], 8, 4), ValueError, True),
    ("patch_volume", "weight group count", lambda m: m.patch_volume(L, R, torch.zeros(4, 2, 2), 8, 4), ValueError,
     True),
    ("patch_volume", "max_disp % k != 0", lambda m: m.patch_volume(L, R, W2, 7, 4), ValueError, True),
    ("patch_volume", "integer weight", lambda m: m.patch_volume(L, R, W2.long(), 8, 4), TypeError, True),
    ("multi_range_volumes", "weights not a sequence", lambda m: m.multi_range_volumes(L, R, None, (4, 8), 4),
     TypeError, False),
    ("multi_range_volumes", "ranges not increasing", lambda m: m.multi_range_volumes(L, R, (W2, W4), (4, 4, 16), 4),
     ValueError, True),
    ("multi_range_volumes", "range < 1", lambda m: m.multi_range_volumes(L, R, (W2,), (0, 8), 4), ValueError, True),
    ("multi_range_volumes", "range not a multiple of the first",
     lambda m: m.multi_range_volumes(L, R, (W2, W4), (4, 6, 16), 4), ValueError, True),
    ("multi_range_volumes", "weight count", lambda m: m.multi_range_volumes(L, R, (W2,), (4, 8, 16), 4), ValueError,
     True),
    ("multi_range_volumes", "weight patch size", lambda m: m.multi_range_volumes(L, R, (W4, W2), (4, 8, 16), 4),
     ValueError, True),
    ("geo_volume_lookup", "disp rank or channels", lambda m: m.geo_volume_lookup([V], D[0], (1.0,), (2,), 4),
     ValueError, True),
    ("geo_volume_lookup", "volumes not a sequence", lambda m: m.geo_volume_lookup(V, D, (1.0,), (2,), 4), TypeError,
     False),
    ("geo_volume_lookup", "volume rank", lambda m: m.geo_volume_lookup([V[0]], D, (1.0,), (2,), 4), ValueError, True),
    ("geo_volume_lookup", "volume B, H, W differ from disp",
     lambda m: m.geo_volume_lookup([V[..., :4]], D, (1.0,), (2,), 4), ValueError, True),
    ("geo_volume_lookup", "volumes, scales, levels lengths", lambda m: m.geo_volume_lookup([V, V], D, (1.0,), (2,), 4),
     ValueError, True),
    ("geo_volume_lookup", "scale not finite", lambda m: m.geo_volume_lookup([V], D, (float("nan"),), (2,), 4),
     ValueError, True),
    ("geo_volume_lookup", "levels < 1", lambda m: m.geo_volume_lookup([V], D, (1.0,), (0,), 4), ValueError, True),
    ("geo_volume_lookup", "levels past the pyramid", lambda m: m.geo_volume_lookup([V], D, (1.0,), (5,), 4),
     ValueError, True),
    ("geo_volume_lookup", "radius < 0", lambda m: m.geo_volume_lookup([V], D, (1.0,), (2,), -1), ValueError, True),
    ("geo_volume_lookup", "radius > 2**24", lambda m: m.geo_volume_lookup([V], D, (1.0,), (2,), 2**24 + 1),
     ValueError, True),
    ("geo_volume_lookup", "integer volume", lambda m: m.geo_volume_lookup([V.long()], D, (1.0,), (2,), 4), TypeError,
     True),
    ("corr_lookup", "corr B, H, W differ from disp", lambda m: m.corr_lookup(CORR[:, :2], D, 2, 4), ValueError, True),
    ("corr_lookup", "corr rank", lambda m: m.corr_lookup(CORR[0], D, 2, 4), ValueError, True),
    ("corr_lookup", "levels < 1", lambda m: m.corr_lookup(CORR, D, 0, 4), ValueError, True),
    ("corr_lookup", "levels past the pyramid", lambda m: m.corr_lookup(CORR, D, 4, 4), ValueError, True),
    ("feature_corr_lookup", "left/right B, C, H differ",
     lambda m: m.feature_corr_lookup(L, R[:, :4], D, 2, 4), ValueError, True),
    ("feature_corr_lookup", "left W differs from disp", lambda m: m.feature_corr_lookup(L[..., :4], R, D, 2, 4),
     ValueError, True),
    ("feature_corr_lookup", "left/right dtypes differ", lambda m: m.feature_corr_lookup(L, R.double(), D, 2, 4),
     TypeError, True),
    ("feature_corr_lookup", "levels past the pyramid", lambda m: m.feature_corr_lookup(L, R, D, 65, 1), ValueError,
     True),
    ("all_pairs_correlation", "left/right rank != 4", lambda m: m.all_pairs_correlation(L[0], R), ValueError, False),
    ("all_pairs_correlation", "left/right B, C, H differ",
     lambda m: m.all_pairs_correlation(L, torch.zeros(2, 8, 3, 6)), ValueError, False),
    ("all_pairs_correlation", "left/right dtypes differ", lambda m: m.all_pairs_correlation(L, R.double()),
     TypeError, False),
    ("all_pairs_correlation", "integer features", lambda m: m.all_pairs_correlation(L.long(), R.long()), TypeError,
     False),
    ("geometry_lookup", "left without right", lambda m: m.geometry_lookup([V], D, (1.0,), (2,), 4, None, L, None, 2),
     ValueError, True),
    ("geometry_lookup", "corr and left/right", lambda m: m.geometry_lookup([V], D, (1.0,), (2,), 4, CORR, L, R, 2),
     ValueError, True),
    ("geometry_lookup", "nothing to look up", lambda m: m.geometry_lookup([], D, (), (), 4, None, None, None, 2),
     ValueError, True),
    ("geometry_lookup", "corr_levels past the pyramid",
     lambda m: m.geometry_lookup([V], D, (1.0,), (2,), 4, CORR, None, None, 4), ValueError, True),
    ("context_upsample", "disp_low rank or channels", lambda m: m.context_upsample(DL[0], UW), ValueError, True),
    ("context_upsample", "up_weights channels or batch", lambda m: m.context_upsample(DL, UW[:, :8]), ValueError,
     True),
    ("context_upsample", "sizes not one whole factor", lambda m: m.context_upsample(DL, UW[..., :19]), ValueError,
     True),
    ("context_upsample", "integer input", lambda m: m.context_upsample(DL.long(), UW), TypeError, True),
    ("context_upsample", "dtypes differ", lambda m: m.context_upsample(DL, UW.double()), TypeError, True),
]


def _readme_table() -> dict:
    """``{(op, check): (error name, message)}`` from the README's Input checks table."""
    table = {}
    with open(README) as f:
        for line in f:
            match = re.match(r"^\| `(\w+)` \| ([^|]+) \| `(\w+)` \| `(.+)` \|$", line.strip())
            if match:
                table[(match[1], match[2].strip())] = (match[3], match[4])
    return table


TABLE = _readme_table()
IMPLS = {"op": igev_ext, "reference": reference, "torch.ops": torch.ops.igev_ext}


@pytest.mark.parametrize("case", CHECKS, ids=[f"{c[0]}: {c[1]}" for c in CHECKS])
@pytest.mark.parametrize("impl", list(IMPLS), ids=list(IMPLS))
def test_check_raises_as_documented(case, impl):
    op, check, call, error, native = case
    if impl == "torch.ops" and not native:
        pytest.skip("the schema cannot bind this argument: the public op's Python check is the only one")
    if impl == "torch.ops" and not igev_ext.backend().cpu_kernels:
        pytest.skip("needs the compiled library")
    documented_error, message = TABLE[(op, check)]
    assert documented_error == error.__name__
    with pytest.raises(error) as raised:
        call(IMPLS[impl])
    assert str(raised.value) == message


@pytest.mark.skipif(not igev_ext.backend().cpu_kernels, reason="needs the compiled library")
def test_two_faults_raise_the_first_alike():
    """The Python and the C++ checks run in one order (igev_ext/_checks.py's check_feature_pair and csrc/checks.h's):
    with the channels and the dtypes both wrong, both name the channels."""
    message = "feature_corr_lookup: left (1, 8, 3, 5) and right (1, 4, 3, 5) must agree in B, C, H"
    for impl in (igev_ext, torch.ops.igev_ext):
        with pytest.raises(ValueError) as raised:
            impl.feature_corr_lookup(L, R[:, :4].double(), D, 2, 4)
        assert str(raised.value) == message


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_mismatched_devices_raise():
    with pytest.raises(ValueError, match="left and right must be on the same device"):
        igev_ext.gwc_volume(L, R.cuda(), 4, 4)
    with pytest.raises(ValueError, match=r"volumes\[0\] is on cuda:0, disp on cpu"):
        igev_ext.geo_volume_lookup([V.cuda()], D, (1.0,), (2,), 4)
    with pytest.raises(ValueError, match="disp_low and up_weights must be on one device"):
        igev_ext.context_upsample(DL, UW.cuda())


def test_readme_documents_every_check():
    assert {(op, check) for op, check, *_ in CHECKS} == set(TABLE)
