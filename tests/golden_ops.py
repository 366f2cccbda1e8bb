"""Every op's CPU outputs and gradients on fixed inputs, saved once from the kernels before a refactoring
(``python tests/golden_ops.py --write``, commit b5c4e21) and compared bitwise by tests/test_golden_ops.py
after it: a refactoring that is meant to keep the numerics must keep every bit.

Each case runs one op in each float dtype on seeded inputs, some channels-last or strided, and its backward
with a seeded output gradient. The encoding case covers the in-place gradient sums over iterations.
"""

import sys
from pathlib import Path

import torch

import igev_ext

GOLDEN = Path(__file__).with_name("data") / "golden_ops.pt"
DTYPES = (torch.float32, torch.float64, torch.float16, torch.bfloat16)


def _inputs(seed: int, dtype):
    g = torch.Generator().manual_seed(seed)

    def randn(*shape, scale=1.0):
        return (torch.randn(*shape, generator=g, dtype=torch.float64) * scale).to(dtype)

    left, right = randn(2, 8, 2, 9), randn(2, 8, 2, 9)
    return {
        "left": left, "right": right, "left_cl": left.contiguous(memory_format=torch.channels_last),
        "right_strided": torch.stack([right, right], -1).flatten(-2)[..., ::2],
        "weight2": randn(4, 4, 2), "weight4": randn(4, 4, 4, 1, 1),
        "volumes": [randn(2, 4, 12, 2, 9), randn(2, 4, 6, 2, 9).transpose(3, 4).contiguous().transpose(3, 4),
                    randn(2, 2, 5, 2, 9)],
        "disp": torch.rand(2, 1, 2, 9, generator=g, dtype=torch.float64).float() * 14 - 2,
        "disp_low": randn(2, 1, 3, 4, scale=4.0), "up_weights": randn(2, 9, 12, 16),
    }


def _cases(x):
    """``{name: (fn of its differentiable inputs, those inputs)}``."""
    corr = igev_ext.all_pairs_correlation(x["left"], x["right"])
    encoding_volumes = [x["volumes"][0], x["volumes"][1], x["volumes"][2][:, :, :3]]

    def encoding(v0, v1, v2, left, right, mode):
        step = igev_ext.CombinedGeoEncoding([v0, v1, v2], left, right, corr_mode=mode)
        return [sum(parts) for parts in zip(*(step(x["disp"] * s) for s in (1.0, 0.6, 1.3)))]

    return {
        "gwc_volume": (lambda l, r: igev_ext.gwc_volume(l, r, 7, 4), [x["left_cl"], x["right_strided"]]),
        "patch_volume": (lambda l, r, w: igev_ext.patch_volume(l, r, w, 8, 4), [x["left"], x["right"], x["weight2"]]),
        "multi_range_volumes": (lambda l, r, a, b: igev_ext.multi_range_volumes(l, r, [a, b], (3, 6, 12), 4),
                                [x["left"], x["right_strided"], x["weight2"], x["weight4"]]),
        "geo_volume_lookup": (lambda a, b, c: igev_ext.geo_volume_lookup([a, b, c], x["disp"], (1.0, 0.5, 0.25),
                                                                         (2, 1, 3), 4), x["volumes"]),
        "corr_lookup": (lambda c: igev_ext.corr_lookup(c, x["disp"], 2, 4), [corr.to(x["left"].dtype)]),
        "feature_corr_lookup": (lambda l, r: igev_ext.feature_corr_lookup(l, r, x["disp"], 2, 3),
                                [x["left_cl"], x["right"]]),
        "geometry_lookup": (lambda a, l, r: igev_ext.geometry_lookup([a], x["disp"], (0.5,), (2,), 4, left=l,
                                                                     right=r), [x["volumes"][0], x["left"],
                                                                                x["right"]]),
        "context_upsample": (lambda d, w: igev_ext.context_upsample(d, w), [x["disp_low"], x["up_weights"]]),
        "encoding_stored": (lambda *t: encoding(*t, "stored"), [*encoding_volumes, x["left"], x["right"]]),
        "encoding_features": (lambda *t: encoding(*t, "features"), [*encoding_volumes, x["left"], x["right"]]),
    }


def compute():
    """``{(case, dtype name): (outputs, gradients)}`` of the current build's CPU kernels."""
    results = {}
    for seed, dtype in enumerate(DTYPES):
        for name, (fn, inputs) in _cases(_inputs(seed, dtype)).items():
            leaves = [t.detach().requires_grad_() for t in inputs]
            outputs = fn(*leaves)
            outputs = list(outputs) if isinstance(outputs, (list, tuple)) else [outputs]
            g = torch.Generator().manual_seed(1000 + seed)
            grads = [torch.randn(o.shape, generator=g, dtype=torch.float64).to(o.dtype) for o in outputs]
            inputs_grads = torch.autograd.grad(outputs, leaves, grads)
            results[(name, str(dtype))] = ([o.detach() for o in outputs], list(inputs_grads))
    return results


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/golden_ops.py --write")
    torch.save(compute(), GOLDEN)
    print(f"wrote {GOLDEN} ({GOLDEN.stat().st_size} bytes)")
