"""Peak RSS of IGEV++'s context network at Middlebury-F size (1984x2880), lean inference, one process per
run: `python cnet_peak_rss.py banded|whole`. "whole" sets band_bytes past the stage's activation, so the
stem and layer1 run in one piece (the layering before 2026-12-25); "banded" keeps the default."""
import resource
import sys
import time

import torch

from igevpp.models import IGEVPlusPlus
from igevpp.models.common import normalize

torch.manual_seed(0)
model = IGEVPlusPlus(backend="native").eval()
cnet = model.cnet
if sys.argv[1] == "whole":
    cnet.band_bytes = 2**62
image = normalize(torch.rand(1, 3, 1984, 2880) * 255)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
start = time.perf_counter()
with torch.no_grad():
    outputs = cnet(image, num_layers=model.n_gru_layers, lean=True)
seconds = time.perf_counter() - start
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
checksum = sum(float(x.double().sum()) for level in outputs for x in level)
print(f"{sys.argv[1]}: band rows {cnet.band_rows(image)}, peak RSS {peak:.0f} MiB ({before:.0f} before the call), "
      f"{seconds:.1f} s, checksum {checksum:.6f}")
