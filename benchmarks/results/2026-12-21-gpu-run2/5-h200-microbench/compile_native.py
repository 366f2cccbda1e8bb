# Scratch (not committed): torch.compile of native's lookup loop against torch.compile of the reference's.
import sys, traceback
import torch
from igev_ext import bench
from igev_ext.ops import geometry_lookup as gl

original = bench.compiled_if
cases = [gl.LookupCase("train", 8, 64, 192, 22), gl.LookupCase("kitti", 1, 96, 312, 32, backward=(False,))]
for case in cases:
    for backward in case.backward:
        times = {}
        for label, impl, compile_all in (("native eager", "native", False), ("native compiled", "native", True),
                                          ("reference compiled", "compiled", True)):
            bench.compiled_if = (lambda i, f: torch.compile(f, dynamic=False)) if compile_all else original
            try:
                fn = case.runner(impl, backward, "cuda")
                fn(); fn(); torch.cuda.synchronize()
                times[label] = round(bench.time_ms(fn, "cuda", budget_s=2.0), 3)
            except Exception as error:
                times[label] = f"failed: {type(error).__name__}: {str(error)[:300]}"
            print(case.name, case.describe(), "fwd+bwd" if backward else "fwd", label, times[label], flush=True)
        torch._dynamo.reset()
