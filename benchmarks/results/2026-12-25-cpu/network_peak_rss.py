"""Peak RSS of one IGEV++ inference at Middlebury-F size (1984x2880), one process per run:
`python network_peak_rss.py banded|whole|reference [iters]`. "banded" is the native network as it is,
"whole" the native network with its context stem in one piece (band_bytes past the stage's activation),
"reference" the network on the reference ops, in the official order."""
import resource
import sys
import time

import torch

from igevpp.models import IGEVPlusPlus

mode, iters = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 2
torch.manual_seed(0)
model = IGEVPlusPlus(backend="reference" if mode == "reference" else "native").eval()
if mode == "whole":
    model.cnet.band_bytes = 2**62
generator = torch.Generator().manual_seed(0)
left, right = (torch.rand((1, 3, 1984, 2880), generator=generator) * 255 for _ in range(2))
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
start = time.perf_counter()
with torch.no_grad():
    disp = model(left, right, iters=iters, test_mode=True)
seconds = time.perf_counter() - start
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(f"{mode}, {iters} iterations: peak RSS {peak:.0f} MiB ({before:.0f} before the call), {seconds:.0f} s, "
      f"disparity mean {disp.double().mean().item():.6f}")
