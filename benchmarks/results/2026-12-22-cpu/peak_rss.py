"""One native IGEV++ training step on the CPU (igev bench's ModelCase): its loss, the process's peak resident memory
and the step's time, for comparing two trees' libraries in fresh processes (README.md next to it).

    PYTHONPATH=TREE:TREE/python python3 peak_rss.py [ITERATIONS]
"""
import resource
import sys
import time

import torch

from igevpp.bench import ModelCase

torch.set_num_threads(1)
iterations = int(sys.argv[1]) if len(sys.argv) > 1 else 22
_, step = ModelCase("cpu", "igev++", 1, 96, 256, iterations, train_step=True).build("native", "cpu")
start = time.perf_counter()
loss = step()
print(f"loss {float(loss):.6f}  peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB  "
      f"step {time.perf_counter() - start:.1f} s")
