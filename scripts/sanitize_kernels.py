"""Runs every native op's passes on small, awkward shapes: the workload for compute-sanitizer.

    compute-sanitizer --tool memcheck python3 scripts/sanitize_kernels.py --device cuda

Two parts. The kernel paths named here: shapes with W < D, W = 1, odd widths, several channel chunks
and B > 1; every dtype; the tiled (k = 2, 4) and direct (k = 3) patch kernels and the fused
multi-range gathers; the lookups with disparities in range, negative and far out, and their
disparity gradients; the one-op geometry_lookup (stored and on-the-fly correlation) and the in-place
gradient sums of training. Then every op of the registry (``igev_ext._registry.OPS``) through its
``igev verify`` cases (:func:`igev_ext.verify.check_differential`: forward and backward against float64
reference math), so an op added to the registry is sanitized without an edit here; an op whose cases
reach its kernel paths has no targeted part (the convex upsampling: its cases span several CUDA blocks,
B > 1 and every dtype). Exits non-zero if an output or gradient differs from the reference, so a run
also checks the values it touched.
"""

import argparse
import sys

import torch

import igev_ext
from igev_ext import reference, verify
from igev_ext._registry import OPS

SHAPES = [(1, 8, 3, 5, 7, 4), (2, 12, 2, 1, 6, 3), (2, 40, 3, 67, 20, 2), (1, 16, 1, 130, 70, 8)]
DTYPES = {"float32": torch.float32, "float64": torch.float64, "float16": torch.float16, "bfloat16": torch.bfloat16}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--dtypes", nargs="+", choices=list(DTYPES), default=list(DTYPES),
                        help="a subset for the slow tools (racecheck replays every shared-memory access)")
    parser.add_argument("--verify-cases", type=int, default=2, metavar="N",
                        help="registry cases per op and dtype (default 2)")
    args = parser.parse_args(argv)
    dtypes = [DTYPES[name] for name in args.dtypes]
    generator = torch.Generator().manual_seed(0)
    failures = 0
    for batch, channels, height, width, max_disp, groups in SHAPES:
        for dtype in dtypes:
            def make(*shape):
                return torch.randn(shape, generator=generator).to(args.device, dtype).requires_grad_()

            left, right = make(batch, channels, height, width), make(batch, channels, height, width)
            weight = make(groups, groups, 2)  # the tiled path's patch sizes 2 and 4, the direct path's 3
            weight4, weight3 = make(groups, groups, 4), make(groups, groups, 3)
            volume = make(batch, groups, max_disp, height, width)
            # Disparities in range, negative and far out (touching no bin).
            disp = (torch.rand(batch, 1, height, width, generator=generator) * (max_disp + 10) - 5).to(args.device)
            disp.view(-1)[0] = 1e4
            disp_grad = disp.double().requires_grad_()
            corr_levels = 2 if width >= 2 else 1
            corr = igev_ext.all_pairs_correlation(left, right)
            outputs = (igev_ext.gwc_volume(left, right, max_disp, groups),
                       igev_ext.patch_volume(left, right, weight, 2 * max_disp, groups),
                       igev_ext.geo_volume_lookup([volume], disp, (0.5,), (2,), 3)[0],
                       igev_ext.corr_lookup(corr, disp, corr_levels, 4),
                       igev_ext.feature_corr_lookup(left, right, disp, corr_levels, 4),
                       igev_ext.geo_volume_lookup([volume], disp_grad, (0.5,), (2,), 3, disp_grad=True)[0],
                       igev_ext.feature_corr_lookup(left, right, disp_grad, corr_levels, 4, disp_grad=True),
                       igev_ext.patch_volume(left, right, weight4, 4 * max_disp, groups),
                       igev_ext.patch_volume(left, right, weight3, 3 * max_disp, groups),
                       # the fused op's gathers: rows of four (k = 2, 4) and single rows (k = 3)
                       *igev_ext.multi_range_volumes(left, right, (weight, weight4),
                                                     (max_disp, 2 * max_disp, 4 * max_disp), groups),
                       *igev_ext.multi_range_volumes(left, right, (weight3,), (max_disp, 3 * max_disp), groups),
                       *igev_ext.geometry_lookup([volume, volume], disp, (0.5, 1.0), (2, 1), 3, corr=corr,
                                                 corr_levels=corr_levels),
                       *igev_ext.geometry_lookup([volume], disp, (0.5,), (2,), 3, left=left, right=right,
                                                 corr_levels=corr_levels))
            inputs = (left, right, weight, weight4, weight3, volume, disp_grad)
            grads = torch.autograd.grad(outputs, inputs, [torch.ones_like(o) for o in outputs])
            # A training step's in-place gradient sums, twice into the same buffers (two iterations).
            volume_sum, corr_sum = torch.ops.igev_ext.gradient_sum_buffers([volume, corr])
            volume_taps = volume_sum.new_ones(batch, 2 * groups * 7, height, width)
            corr_taps = corr_sum.new_ones(batch, corr_levels * 9, height, width)
            torch.ops.igev_ext.geo_volume_lookup_backward_accumulate([volume_sum], [volume_taps] * 2, [disp] * 2,
                                                                     [0.5], [2], 3)
            torch.ops.igev_ext.corr_lookup_backward_accumulate(corr_sum, [corr_taps] * 2, [disp] * 2, corr_levels, 4)
            with torch.no_grad():
                # float64 references on the CPU: the sanitizer then sees our kernels, not the reference's
                # torch ops (im2col's resize copies uninitialised bytes, which initcheck reports).
                l64, r64, v64 = (t.double().cpu() for t in (left, right, volume))
                c64 = reference.all_pairs_correlation(l64, r64)
                weight, weight4, weight3, disp = (t.cpu() for t in (weight, weight4, weight3, disp))
                expected = (reference.gwc_volume(l64, r64, max_disp, groups),
                            reference.patch_volume(l64, r64, weight.double(), 2 * max_disp, groups),
                            reference.geo_volume_lookup([v64], disp.double(), (0.5,), (2,), 3)[0],
                            reference.corr_lookup(c64, disp.double(), corr_levels, 4),
                            reference.feature_corr_lookup(l64, r64, disp.double(), corr_levels, 4),
                            None, None,  # the disparity-gradient passes: checked by their gradients' finiteness
                            reference.patch_volume(l64, r64, weight4.double(), 4 * max_disp, groups),
                            reference.patch_volume(l64, r64, weight3.double(), 3 * max_disp, groups),
                            *reference.multi_range_volumes(l64, r64, (weight.double(), weight4.double()),
                                                           (max_disp, 2 * max_disp, 4 * max_disp), groups),
                            *reference.multi_range_volumes(l64, r64, (weight3.double(),), (max_disp, 3 * max_disp),
                                                           groups),
                            *reference.geometry_lookup([v64, v64], disp.double(), (0.5, 1.0), (2, 1), 3,
                                                       corr=c64,
                                                       corr_levels=corr_levels),
                            *reference.geometry_lookup([v64], disp.double(), (0.5,), (2,), 3, left=l64, right=r64,
                                                       corr_levels=corr_levels))
            with torch.enable_grad():
                v64g, c64g = v64.requires_grad_(), c64.requires_grad_()
                summed = torch.autograd.grad(
                    (reference.geo_volume_lookup([v64g], disp.double(), (0.5,), (2,), 3)[0].sum() +
                     reference.corr_lookup(c64g, disp.double(), corr_levels, 4).sum()) * 2, (v64g, c64g))
            # grid_sample normalises by W - 1: at W = 1 the reference correlation lookups have no value
            correlation_outputs = {3, 4, len(outputs) - 3, len(outputs) - 1}
            skipped = correlation_outputs if width == 1 else set()
            tolerance = {torch.float64: 1e-9, torch.float32: 1e-4}.get(dtype, 5e-2)
            for index, (out, exp) in enumerate(zip(outputs, expected)):
                if exp is None or index in skipped:
                    continue
                error = (out.double().cpu() - exp).abs().max().item() / max(exp.abs().max().item(), 1.0)
                if not error <= tolerance:
                    failures += 1
                    print(f"FAIL shape {(batch, channels, height, width, max_disp, groups)} {dtype}: error {error}")
            for name, out, exp in (("volume", volume_sum, summed[0]), ("correlation", corr_sum, summed[1])):
                if width == 1 and name == "correlation":
                    continue
                error = (out.double().cpu() - exp).abs().max().item() / max(exp.abs().max().item(), 1.0)
                if not error <= tolerance:
                    failures += 1
                    print(f"FAIL shape {(batch, channels, height, width, max_disp, groups)} {dtype}: "
                          f"{name} gradient sum error {error}")
            assert all(torch.isfinite(g).all() for g in grads)
    # verify's case of seed s runs in DTYPES[s % 4]: the seeds of the asked dtypes
    seeds = [seed for seed in range(len(verify.DTYPES) * args.verify_cases)
             if verify.DTYPES[seed % len(verify.DTYPES)] in dtypes]
    registry_cases = 0
    for name in OPS:
        report = verify.OpReport(name, args.device)
        for seed in seeds:
            verify.check_differential(name, torch.device(args.device), seed, report)
        registry_cases += report.cases
        failures += len(report.failures)
        for failure in report.failures:
            print(f"FAIL {name} {failure}")
    if args.device == "cuda":
        torch.cuda.synchronize()
    print(f"sanitize_kernels: {len(SHAPES) * len(dtypes)} cases on {args.device} and {registry_cases} registry "
          f"cases of {len(OPS)} ops, {failures} failures")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
