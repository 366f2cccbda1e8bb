"""What ``igev train`` reports while it runs: progress lines and, on a terminal, a bar."""

import sys
import time
from typing import Dict, List

import torch
import torch.distributed as dist

from .distributed import Distributed


class Progress:
    """Training progress on rank 0: a line every ``every`` steps and at step ``last`` (loss, EPE,
    learning rate, it/s, averaged over the steps since the previous line and over the processes),
    and on a terminal a bar towards ``total`` between the lines, redrawn at most twice a second.

    Every process must call :meth:`update` at every step (the line's averages are all-reduced).
    """

    def __init__(self, total: int, last: int, start: int, every: int, ddp: Distributed, stream=None):
        self.total, self.last, self.every, self.ddp = total, last, every, ddp
        self.stream = stream if stream is not None else sys.stdout
        self.tty = ddp.is_main and self.stream.isatty()
        self.history: List[Dict[str, float]] = []
        self._reset(start)
        self._drawn = 0.0

    def _reset(self, step: int) -> None:
        self._since, self._count, self._sums = step, 0, None
        self._clock = time.perf_counter()

    def update(self, step: int, loss: torch.Tensor, metrics: Dict[str, torch.Tensor], lr: float) -> None:
        values = torch.stack([loss.detach().float()] + [metrics[k].float() for k in ("epe", "1px", "3px", "5px")])
        self._sums = values if self._sums is None else self._sums + values
        self._count += 1
        if step % self.every == 0 or step == self.last:
            self._line(step, lr)
        elif self.tty and time.perf_counter() - self._drawn > 0.5:
            self._bar(step, lr)

    def _rate(self, step: int) -> float:
        return (step - self._since) / max(time.perf_counter() - self._clock, 1e-9)

    def _bar(self, step: int, lr: float) -> None:
        means = (self._sums / self._count).tolist()
        filled = int(30 * step / self.total)
        self.stream.write(f"\r\033[K[{'#' * filled}{'.' * (30 - filled)}] {step}/{self.total}  loss {means[0]:.4f}  "
                          f"epe {means[1]:.4f}  lr {lr:.2e}  {self._rate(step):.2f} it/s")
        self.stream.flush()
        self._drawn = time.perf_counter()

    def _line(self, step: int, lr: float) -> None:
        sums = torch.cat([self._sums, self._sums.new_tensor([self._count])])
        if self.ddp.enabled:
            dist.all_reduce(sums)
        means = (sums[:-1] / sums[-1]).tolist()
        record = dict(zip(("loss", "epe", "1px", "3px", "5px"), means), step=step, lr=lr, it_s=self._rate(step))
        self.history.append(record)
        if self.ddp.is_main:
            self.stream.write(("\r\033[K" if self.tty else "") +
                              f"step {step}/{self.total}  loss {record['loss']:.4f}  epe {record['epe']:.4f}  "
                              f"3px {record['3px']:.3f}  lr {lr:.2e}  {record['it_s']:.2f} it/s\n")
            self.stream.flush()
        self._reset(step)

    def message(self, text: str) -> None:
        """A line of text from rank 0 (clearing the bar first)."""
        if self.ddp.is_main:
            self.stream.write(("\r\033[K" if self.tty else "") + text + "\n")
            self.stream.flush()
