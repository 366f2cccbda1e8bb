"""Every input check of every op, as the README's "Input checks" table lists it: each raises the
documented error with the argument and the shapes in its message, from the public op and from the
reference (which share the checks), before any kernel runs."""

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

# (op, check as the README names it, call(impl), error, a fragment of the message)
CHECKS = [
    ("gwc_volume", "left/right rank != 4", lambda m: m.gwc_volume(L[0], R[0], 4, 4), ValueError,
     r"left must be \[B, C, H, W\], got shape \(8, 3, 5\)"),
    ("gwc_volume", "left/right shapes differ", lambda m: m.gwc_volume(L, R[..., :4], 4, 4), ValueError,
     r"left and right must have the same shape, got \(1, 8, 3, 5\) and \(1, 8, 3, 4\)"),
    ("gwc_volume", "left/right dtypes differ", lambda m: m.gwc_volume(L, R.double(), 4, 4), TypeError,
     "left and right must have the same dtype"),
    ("gwc_volume", "integer features", lambda m: m.gwc_volume(L.long(), R.long(), 4, 4), TypeError,
     "left must be a floating-point tensor, got dtype torch.int64"),
    ("gwc_volume", "max_disp < 1", lambda m: m.gwc_volume(L, R, 0, 4), ValueError,
     "max_disp must be a positive int, got 0"),
    ("gwc_volume", "num_groups < 1", lambda m: m.gwc_volume(L, R, 4, 0), ValueError,
     "num_groups must be a positive int, got 0"),
    ("gwc_volume", "C % num_groups != 0", lambda m: m.gwc_volume(L, R, 4, 3), ValueError,
     r"channels C = 8 must be a positive multiple of num_groups = 3 \(left shape \(1, 8, 3, 5\)\)"),
    ("patch_volume", "weight rank or trailing sizes", lambda m: m.patch_volume(L, R, W2[0], 8, 4), ValueError,
     r"weight must be \[O, G, k\] or \[O, G, k, 1, 1\], got shape \(4, 2\)"),
    ("patch_volume", "weight group count", lambda m: m.patch_volume(L, R, torch.zeros(4, 2, 2), 8, 4), ValueError,
     r"weight must be \[O, num_groups = 4, k\], got shape \(4, 2, 2\)"),
    ("patch_volume", "max_disp % k != 0", lambda m: m.patch_volume(L, R, W2, 7, 4), ValueError,
     r"max_disp = 7 must be a multiple of the patch size k = 2"),
    ("patch_volume", "integer weight", lambda m: m.patch_volume(L, R, W2.long(), 8, 4), TypeError,
     "weight must be a floating-point tensor"),
    ("multi_range_volumes", "ranges not increasing", lambda m: m.multi_range_volumes(L, R, (W2, W4), (4, 4, 16), 4),
     ValueError, r"ranges must be strictly increasing, got \(4, 4, 16\)"),
    ("multi_range_volumes", "range not a multiple of the first",
     lambda m: m.multi_range_volumes(L, R, (W2, W4), (4, 6, 16), 4), ValueError,
     "range 6 is not a whole multiple of the smallest range 4"),
    ("multi_range_volumes", "weight count", lambda m: m.multi_range_volumes(L, R, (W2,), (4, 8, 16), 4), ValueError,
     r"expected one weight per range after the first \(2 for ranges \(4, 8, 16\)\), got 1"),
    ("multi_range_volumes", "weight patch size", lambda m: m.multi_range_volumes(L, R, (W4, W2), (4, 8, 16), 4),
     ValueError, r"weight of shape \(4, 4, 4\) has patch size 4, its range needs 2"),
    ("geo_volume_lookup", "disp rank or channels", lambda m: m.geo_volume_lookup([V], D[0], (1.0,), (2,), 4),
     ValueError, r"disp must be \[B, 1, H, W\], got shape \(1, 3, 5\)"),
    ("geo_volume_lookup", "volume rank", lambda m: m.geo_volume_lookup([V[0]], D, (1.0,), (2,), 4), ValueError,
     r"volumes\[0\] must be \[B, C, D, H, W\], got shape \(4, 12, 3, 5\)"),
    ("geo_volume_lookup", "volume B, H, W differ from disp",
     lambda m: m.geo_volume_lookup([V[..., :4]], D, (1.0,), (2,), 4), ValueError,
     r"volumes\[0\] of shape \(1, 4, 12, 3, 4\) does not match disp of shape \(1, 1, 3, 5\) in B, H, W"),
    ("geo_volume_lookup", "volumes, scales, levels lengths", lambda m: m.geo_volume_lookup([V, V], D, (1.0,), (2,), 4),
     ValueError, "must be non-empty and of one length, got 2, 1 and 1"),
    ("geo_volume_lookup", "levels < 1", lambda m: m.geo_volume_lookup([V], D, (1.0,), (0,), 4), ValueError,
     r"levels\[0\] must be an int >= 1, got 0"),
    ("geo_volume_lookup", "radius < 0", lambda m: m.geo_volume_lookup([V], D, (1.0,), (2,), -1), ValueError,
     "radius must be an int >= 0, got -1"),
    ("geo_volume_lookup", "integer volume", lambda m: m.geo_volume_lookup([V.long()], D, (1.0,), (2,), 4), TypeError,
     r"volumes\[0\] must be floating point, got dtype torch.int64"),
    ("corr_lookup", "corr B, H, W differ from disp", lambda m: m.corr_lookup(CORR[:, :2], D, 2, 4), ValueError,
     r"corr of shape \(1, 2, 5, 6\) does not match disp of shape \(1, 1, 3, 5\) in B, H, W"),
    ("corr_lookup", "corr rank", lambda m: m.corr_lookup(CORR[0], D, 2, 4), ValueError,
     r"corr must be \[B, H, W, W2\], got shape \(3, 5, 6\)"),
    ("corr_lookup", "levels < 1", lambda m: m.corr_lookup(CORR, D, 0, 4), ValueError, "levels must be an int >= 1"),
    ("feature_corr_lookup", "left/right B, C, H differ",
     lambda m: m.feature_corr_lookup(L, R[:, :4], D, 2, 4), ValueError,
     r"left \(1, 8, 3, 5\) and right \(1, 4, 3, 5\) must agree in B, C, H"),
    ("feature_corr_lookup", "left W differs from disp", lambda m: m.feature_corr_lookup(L[..., :4], R, D, 2, 4),
     ValueError, r"left of shape \(1, 8, 3, 4\) does not match disp of shape \(1, 1, 3, 5\) in B, H, W"),
    ("feature_corr_lookup", "left/right dtypes differ", lambda m: m.feature_corr_lookup(L, R.double(), D, 2, 4),
     TypeError, "left and right must have the same dtype"),
    ("context_upsample", "disp_low rank or channels", lambda m: m.context_upsample(DL[0], UW), ValueError,
     r"disp_low must be \[B, 1, h, w\], got shape \(1, 3, 5\)"),
    ("context_upsample", "up_weights channels or batch", lambda m: m.context_upsample(DL, UW[:, :8]), ValueError,
     r"up_weights must be \[B, 9, f\*h, f\*w\] for disp_low of shape \(1, 1, 3, 5\), got shape \(1, 8, 12, 20\)"),
    ("context_upsample", "sizes not one whole factor", lambda m: m.context_upsample(DL, UW[..., :19]), ValueError,
     r"must be a whole multiple f >= 1 of disp_low of shape \(1, 1, 3, 5\) in both H and W"),
    ("context_upsample", "integer input", lambda m: m.context_upsample(DL.long(), UW), TypeError,
     "disp_low must be a floating-point tensor, got dtype torch.int64"),
]


@pytest.mark.parametrize("case", CHECKS, ids=[f"{c[0]}: {c[1]}" for c in CHECKS])
@pytest.mark.parametrize("impl", [igev_ext, reference], ids=["op", "reference"])
def test_check_raises_as_documented(case, impl):
    op, _, call, error, message = case
    with pytest.raises(error, match=rf"^{op}\b.*{message}"):
        call(impl)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_mismatched_devices_raise():
    with pytest.raises(ValueError, match="left and right must be on the same device"):
        igev_ext.gwc_volume(L, R.cuda(), 4, 4)
    with pytest.raises(ValueError, match=r"volumes\[0\] is on cuda:0, disp on cpu"):
        igev_ext.geo_volume_lookup([V.cuda()], D, (1.0,), (2,), 4)
    with pytest.raises(ValueError, match="disp_low and up_weights must be on one device"):
        igev_ext.context_upsample(DL, UW.cuda())


def test_readme_documents_every_check():
    with open(README) as f:
        rows = {tuple(cell.strip(" `") for cell in line.strip().strip("|").split("|")[:2])
                for line in f if re.match(r"^\| `\w+` \|", line)}
    assert {(op, check) for op, check, *_ in CHECKS} <= rows
