"""A/B of the IGEV++ training step (B8 256x768 bf16, 22 iters) on one card: variants of the native network."""
import sys, time
import torch
from torch.profiler import ProfilerActivity, profile
from igev_ext.bench import time_ms, peak_mib
from igevpp.bench import ModelCase

variant = sys.argv[1]
iters = int(sys.argv[2]) if len(sys.argv) > 2 else 22
import os
dev = os.environ.get("AB_DEVICE", "cuda")
case = ModelCase("train", "igev++", 8, 256, 768, iters, train_step=True, dtype=torch.bfloat16) if dev == "cuda" else ModelCase("train", "igev++", 1, 64, 128, iters, train_step=True)
impl = variant.split("+")[0]
network, step = case.build(impl, dev)
if "cl" in variant.split("+"):
    for module in network.modules():
        if isinstance(module, (torch.nn.Conv2d, torch.nn.Conv3d)):
            fmt = torch.channels_last if module.weight.dim() == 4 else torch.channels_last_3d
            module.weight.data = module.weight.data.contiguous(memory_format=fmt)
if "cla" in variant.split("+"):  # every convolution sees channels-last input (and weights)
    def _to_cl(module, args):
        fmt = torch.channels_last if args[0].dim() == 4 else torch.channels_last_3d
        return (args[0].contiguous(memory_format=fmt),) + tuple(args[1:])
    for module in network.modules():
        if isinstance(module, (torch.nn.Conv2d, torch.nn.Conv3d, torch.nn.ConvTranspose2d, torch.nn.ConvTranspose3d)):
            fmt = torch.channels_last if module.weight.dim() == 4 else torch.channels_last_3d
            module.weight.data = module.weight.data.contiguous(memory_format=fmt)
            module.register_forward_pre_hook(_to_cl)
if "nobm" in variant.split("+"):  # the official train_stereo.py: no cuDNN autotuner
    import contextlib, igevpp.training.recipe as recipe
    recipe._cudnn_autotuned = contextlib.nullcontext
if "cu" in variant.split("+"):
    network.update_block.compile(dynamic=False)
t0 = time.perf_counter()
loss = step(); dev == 'cuda' and torch.cuda.synchronize()
print(f"{variant}: first step {time.perf_counter()-t0:.1f} s, loss {loss.item():.6f}", flush=True)
if "prof" in variant.split("+"):
    step(); torch.cuda.synchronize()
    with profile(activities=[ProfilerActivity.CUDA]) as prof:
        step(); torch.cuda.synchronize()
    table = prof.key_averages().table(sort_by="self_cuda_time_total", row_limit=40, max_name_column_width=90)
    print(table)
    total = sum(e.self_device_time_total for e in prof.key_averages()) / 1e3
    layout = sum(e.self_device_time_total for e in prof.key_averages() if "nchwToNhwc" in e.key or "nhwcToNchw" in e.key) / 1e3
    print(f"KERNELS total {total:.1f} ms, layout transposes {layout:.1f} ms")
    sys.exit()
ms = time_ms(step, dev, budget_s=6.0, max_reps=12)
mib = peak_mib(step, dev) or 0
print(f"RESULT {variant}: {ms:.3f} ms, peak {mib:.0f} MiB, loss {step().item():.6f}", flush=True)
