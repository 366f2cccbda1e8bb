"""Validation while training (``--validate-every``): on samples held out of the training set or on an
evaluation set of ``igev eval`` (:mod:`igevpp.evaluate`, with its official masks and averaging)."""

import copy
import math
from typing import Callable, Dict, List, Optional, Sequence

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import Dataset

from .. import evaluate, metrics
from .distributed import Distributed
from .recipe import TrainError

VALID_ITERS = 32  # the official train scripts' valid_iters (both)
REPORTED = ("epe", "bad1", "bad3", "d1")  # the line's metrics; every metric goes to the curves


def combine(summaries: Sequence[Dict[str, float]], pool_pixels: bool, regions: Sequence[str] = ("",)) -> Dict[str, float]:
    """One summary of several :meth:`igevpp.metrics.MetricAccumulator.summary` (the processes' shares of
    one set), as one accumulator over all their images would give: EPE weighted by images, rates by pixels
    (``pool_pixels``) or by images; each of ``regions`` (a summary's keys suffixed ``-region``, as
    :func:`igevpp.evaluate.evaluate` gives KITTI 2012's ``noc`` and ``all``; ``""``: unsuffixed) on its own."""
    result = {}
    for region in regions:
        def key(metric: str, region: str = region) -> str:
            return evaluate.region_key(metric, region)

        images = sum(s[key("images")] for s in summaries)
        pixels = sum(s[key("pixels")] for s in summaries)
        result.update({key("images"): images, key("pixels"): pixels,
                       key("skipped"): sum(s[key("skipped")] for s in summaries)})
        counted = [s for s in summaries if s[key("images")]]
        for name in summaries[0]:
            if name in result or (region and not name.endswith(f"-{region}")):
                continue  # a count, or another region's metric
            if not counted:
                result[name] = math.nan
                continue
            weight = key("pixels") if pool_pixels and name != key("epe") else key("images")
            result[name] = sum(s[name] * s[weight] for s in counted) / sum(s[weight] for s in counted)
    return result


class Validation:
    """A validation set and how to score a network on it, sharded over the processes.

    Build it with :meth:`holdout` or :meth:`named`.
    """

    def __init__(self, label: str, count: int, pool_pixels: bool,
                 score: Callable[[nn.Module, Sequence[int], int], Dict[str, float]], regions: Sequence[str] = ("",),
                 reported: Sequence[str] = REPORTED):
        self.label, self.count, self.pool_pixels, self._score = label, count, pool_pixels, score
        self.regions, self.reported = tuple(regions), tuple(reported)

    @classmethod
    def holdout(cls, dataset: Dataset, indices: Sequence[int], max_disp: float, seed: int) -> "Validation":
        """The training samples ``indices`` of ``dataset`` (left out of training), each with the same
        random crop at every validation; scored where ``valid >= 0.5`` and ``|gt| < max_disp`` (the
        training loss's limit), rates pooled over pixels."""
        indices = list(indices)
        if hasattr(dataset, "set_epoch"):  # a set drawing its augmentation per epoch: always epoch 0's draws
            dataset = copy.copy(dataset)
            dataset.set_epoch(0)

        def score(model: nn.Module, shard: Sequence[int], iters: int) -> Dict[str, float]:
            device = next(model.parameters()).device
            accumulator = metrics.MetricAccumulator(pool_pixels=True)
            for position in shard:
                index = indices[position]
                with torch.random.fork_rng(devices=[]):
                    torch.manual_seed(seed + index)  # the same crop every time
                    left, right, disp, valid = dataset[index]
                pred = model(left[None].to(device), right[None].to(device), iters=iters, test_mode=True)
                accumulator.update(pred[0].float().cpu(), disp, metrics.valid_mask(disp, valid[None], max_disp))
            return accumulator.summary()

        return cls(f"held-out ({len(indices)} training samples)", len(indices), True, score)

    @classmethod
    def named(cls, dataset: str, root: str, model_name: str, limit: Optional[int] = None) -> "Validation":
        """An ``igev eval`` set (:data:`igevpp.evaluate.DATASETS`) under ``root``, its first ``limit`` pairs,
        scored as ``igev eval`` scores it (:func:`igevpp.evaluate.evaluate`; KITTI 2012 per region), the line
        reporting the metrics ``igev eval`` puts first (:data:`igevpp.evaluate.HEADLINE`).

        Raises:
            TrainError: No such set or no sample under ``root``.
        """
        from ..demo import UsageError, predict
        from ..registry import MODELS

        try:
            samples = evaluate.find_samples(dataset, root)[:limit]
        except UsageError as error:
            raise TrainError(f"--val-dataset {dataset} --val-root {root}: {error}") from None
        max_disp = MODELS[model_name].eval_max_disp[dataset]

        def score(model: nn.Module, shard: Sequence[int], iters: int) -> Dict[str, float]:
            return evaluate.evaluate(dataset, [samples[i] for i in shard],
                                     lambda left, right: predict(model, left, right, iters)[0], max_disp,
                                     log=lambda line: None, dense_bound=MODELS[model_name].train.dense_valid_bound)

        return cls(f"{dataset} ({len(samples)} pairs)", len(samples), evaluate.POOL_PIXELS[dataset], score,
                   evaluate.REGIONS.get(dataset, ("",)), evaluate.HEADLINE[dataset])

    def run(self, model: nn.Module, iters: int, ddp: Distributed) -> Dict[str, float]:
        """Scores ``model`` (the bare network, not a DDP wrapper) in eval mode, no gradients; every process
        takes its share of the set; returns the combined summary (every process) and leaves ``model`` in
        eval mode."""
        model.eval()
        with torch.no_grad():
            summary = self._score(model, range(ddp.rank, self.count, ddp.world_size), iters)
        summaries: List[Dict[str, float]] = [summary]
        if ddp.enabled:
            summaries = [None] * ddp.world_size
            dist.all_gather_object(summaries, summary)
        return combine(summaries, self.pool_pixels, self.regions)


def build_validation(args, dataset: Dataset, holdout: Sequence[int], max_disp: float) -> Optional[Validation]:
    """The run's :class:`Validation` (``None`` without ``--validate-every``): ``--val-dataset``'s set, or the
    ``holdout`` samples of the training ``dataset`` scored below ``max_disp`` (the loss's limit).

    Raises:
        TrainError: No ``--val-dataset`` samples under ``--val-root``.
    """
    if not args.validate_every:
        return None
    if args.val_dataset:
        return Validation.named(args.val_dataset, args.val_root, args.model, args.val_limit)
    return Validation.holdout(dataset, holdout, max_disp, args.seed)
