"""What ``igev train`` reports while it runs: progress lines, a tqdm bar with the time remaining (stderr,
on a terminal), and the training curves in TensorBoard event files and a JSON-lines file in ``--logdir``."""

import json
import math
import os
import sys
import time
from typing import Dict, List, Optional

import torch

from ..extras import install_hint
from .distributed import Distributed
from .step import NonFiniteSteps

TRAIN_KEYS = ("loss", "epe", "1px", "3px", "5px")


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    return f"{hours}h{rest // 60:02d}m" if hours else f"{rest // 60}m{rest % 60:02d}s"


class CurveLog:
    """The training curves of rank 0: one JSON object a line in ``LOGDIR/NAME_curves.jsonl`` (always) and
    TensorBoard scalars ``SPLIT/KEY`` in ``LOGDIR`` (when tensorboard is installed), as the official
    ``Logger`` writes them there.

    A run that starts at step ``start`` (a resumed one) keeps the rows up to it and drops later ones (a
    previous run past its last state), in both: TensorBoard's ``purge_step`` hides those events.

    Args:
        logdir: The run's folder (exists).
        name: The experiment name (the file's prefix).
        start: The step this run starts after (0 for a new run).
    """

    def __init__(self, logdir: str, name: str, start: int):
        self.path = os.path.join(logdir, f"{name}_curves.jsonl")
        kept = []
        if start and os.path.isfile(self.path):
            with open(self.path) as previous:
                kept = [line for line in previous if line.strip() and json.loads(line)["step"] <= start]
        self.file = open(self.path, "w")
        self.file.writelines(kept)
        self.file.flush()
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            self.writer, self.note = None, (f"TensorBoard curves are off: the tensorboard package is missing "
                                            f"({install_hint('tensorboard')}); "
                                            f"the curves are in {self.path}")
        else:
            self.writer, self.note = SummaryWriter(log_dir=logdir, purge_step=start + 1), None

    def write(self, split: str, step: int, values: Dict[str, float]) -> None:
        """One row: ``{"split": split, "step": step, **values}``, a non-finite value as ``null`` (strict
        JSON); each value also as the TensorBoard scalar ``split/key``."""
        row = {key: value if math.isfinite(value) else None for key, value in values.items()}
        self.file.write(json.dumps({"split": split, "step": step, **row}) + "\n")
        self.file.flush()
        if self.writer is not None:
            for key, value in values.items():
                self.writer.add_scalar(f"{split}/{key}", value, step)
            self.writer.flush()

    def close(self) -> None:
        self.file.close()
        if self.writer is not None:
            self.writer.close()


class Progress:
    """Training progress: a line every ``every`` steps and at step ``last`` (loss, EPE, 3 px, learning
    rate, skipped steps, it/s, time left; the means over the steps with a finite loss since the previous
    line and over the processes), each also a row of the curves; and on a terminal a tqdm bar on stderr
    between lines.

    Every process must call :meth:`update` at every step (a line's sums are all-reduced); only rank 0
    prints and logs. Between lines nothing is read from the device.

    Args:
        total: The schedule's length (``--num-steps``).
        last: The step this run ends at.
        start: The step this run starts after.
        every: Steps between lines.
        ddp: This process's place in the launch.
        guard: The run's count of skipped steps (read at lines only).
        stream: Where the lines go (rank 0).
        curves: Where the rows go (rank 0), or ``None``.
    """

    def __init__(self, total: int, last: int, start: int, every: int, ddp: Distributed, guard: NonFiniteSteps,
                 stream=None, curves: Optional[CurveLog] = None):
        self.total, self.last, self.start, self.every, self.ddp = total, last, start, every, ddp
        self.guard = guard
        self.stream = stream if stream is not None else sys.stdout
        self.curves = curves
        self.history: List[Dict[str, float]] = []
        self.bar = self._bar() if ddp.is_main else None
        self._began = time.perf_counter()
        self._reset(start)

    def _bar(self):
        try:
            from tqdm import tqdm
        except ImportError:
            return None
        # disable=None: only on a terminal, so a log file gets the lines alone
        return tqdm(total=self.last - self.start, initial=0, desc="igev train", unit="step", file=sys.stderr,
                    disable=None, dynamic_ncols=True, leave=False)

    def _reset(self, step: int) -> None:
        self._since, self._sums = step, None
        self._clock = time.perf_counter()

    def update(self, step: int, loss: torch.Tensor, metrics: Dict[str, torch.Tensor], lr: float) -> None:
        """Adds step ``step``; a step with a non-finite loss or metric stays out of the means (the line's
        ``skipped`` counts the steps :func:`igevpp.training.step.optimizer_step` did not apply)."""
        values = torch.stack([loss.detach().float()] + [metrics[k].float() for k in TRAIN_KEYS[1:]])
        finite = torch.isfinite(values).all()  # a float16 step skipped for its scaled gradients still counts
        values = torch.cat([torch.where(finite, values, torch.zeros_like(values)), finite.float()[None]])
        self._sums = values if self._sums is None else self._sums + values
        if self.bar is not None:
            self.bar.update(1)
        if step % self.every == 0 or step == self.last:
            self._line(step, lr)

    def _line(self, step: int, lr: float) -> None:
        sums = self.ddp.all_reduce(self._sums.clone()).tolist()
        skipped = self.guard.total()
        count = sums[-1]
        means = [s / count if count else float("nan") for s in sums[:-1]]
        now = time.perf_counter()
        rate = (step - self._since) / max(now - self._clock, 1e-9)
        left = (self.last - step) * (now - self._began) / max(step - self.start, 1)
        record = dict(zip(TRAIN_KEYS, means), lr=lr, skipped=skipped, it_s=rate)
        self.history.append(dict(record, step=step))
        if self.ddp.is_main:
            self.message(f"step {step}/{self.total}  loss {record['loss']:.4f}  epe {record['epe']:.4f}  "
                         f"3px {record['3px']:.3f}  lr {lr:.2e}  skipped {skipped}  {rate:.2f} it/s  "
                         f"left {_duration(left)}")
            if self.curves is not None:
                self.curves.write("train", step, record)
            if self.bar is not None:
                self.bar.set_postfix(loss=f"{record['loss']:.4f}", skipped=skipped, refresh=False)
        self._reset(step)

    def message(self, text: str) -> None:
        """A line of text from rank 0 (above the bar)."""
        if not self.ddp.is_main:
            return
        if self.bar is not None:
            self.bar.clear()
        self.stream.write(text + "\n")
        self.stream.flush()
        if self.bar is not None:
            self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
