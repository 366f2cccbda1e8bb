"""Where a network call's peak CUDA memory lies: the allocator's trace, the blocks live at the peak,
grouped by the innermost frame in the project's code."""
import argparse, collections, sys
import torch
sys.path[:0] = [".", "python"]
from igevpp.bench import ModelCase

p = argparse.ArgumentParser()
p.add_argument("--case", default="middlebury-F")
p.add_argument("--impl", default="native")
a = p.parse_args()
case = {"middlebury-F": ModelCase("middlebury-F", "igev++", 1, 1984, 2880, 32),
        "train": ModelCase("train", "igev++", 8, 256, 768, 22, train_step=True, dtype=torch.bfloat16)}[a.case]
_, call = case.build(a.impl, "cuda")
call(); torch.cuda.synchronize()
torch.cuda.reset_peak_memory_stats()
base = torch.cuda.memory_allocated()
torch.cuda.memory._record_memory_history(max_entries=2_000_000, context="all", stacks="python")
out = call(); torch.cuda.synchronize()
snap = torch.cuda.memory._snapshot()
torch.cuda.memory._record_memory_history(enabled=None)
print(f"{a.case} {a.impl}: max_allocated {torch.cuda.max_memory_allocated() / 2**20:.0f} MiB, before the call {base / 2**20:.0f} MiB")
trace = snap["device_traces"][torch.cuda.current_device()]
cur, peak, peak_i, live = 0, 0, -1, {}
for i, e in enumerate(trace):
    if e["action"] == "alloc":
        cur += e["size"]
    elif e["action"] == "free_completed":
        cur -= e["size"]
    if cur > peak:
        peak, peak_i = cur, i
for e in trace[:peak_i + 1]:
    if e["action"] == "alloc":
        live[e["addr"]] = e
    elif e["action"] == "free_completed":
        live.pop(e["addr"], None)

def where(e):
    frames = [f for f in e.get("frames", []) if ("igevpp" in f["filename"] or "igev_ext" in f["filename"]) and "bench.py" not in f["filename"]]
    if not frames:
        return "(outside the project's code)"
    f = frames[0]
    return f"{f['filename'].split('/python/')[-1].split('/main/')[-1]}:{f['line']} {f['name']}"

print(f"traced peak {peak / 2**20:.0f} MiB above the {base / 2**20:.0f} MiB held before, at event {peak_i} of {len(trace)}; live blocks then:")
groups = collections.defaultdict(lambda: [0, 0])
for e in live.values():
    g = groups[where(e)]; g[0] += e["size"]; g[1] += 1
for k, (size, n) in sorted(groups.items(), key=lambda kv: -kv[1][0])[:25]:
    print(f"{size / 2**20:10.1f} MiB  {n:5d} blocks  {k}")
pe = trace[peak_i]
print("the allocation at the peak:", pe["size"] / 2**20, "MiB at", where(pe))
for f in pe.get("frames", [])[:12]:
    print("   ", f["filename"].split("/")[-1], f["line"], f["name"])
