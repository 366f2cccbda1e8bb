"""The training loop of ``igev train``: :func:`train`."""

import sys
import time
from typing import Optional

import torch
import torch.distributed as dist
from torch import nn

from ..demo import UsageError, check_output_path
from ..evaluate import metric_label
from ..pretrained import RANDOM_BACKBONE_WARNING
from ..registry import TrainDefaults
from . import checkpoint, data, memory
from .cli import check_args
from .distributed import Distributed, select_device
from .logs import CurveLog, Progress
from .loss import describe_limits, loss_limits
from .recipe import OFFICIAL, TrainError, build_model, build_optimizer, checkpoint_name, training_convolutions
from .step import NonFiniteSteps, forward_loss, optimizer_step
from .validation import build_validation

def _warn(ddp: Distributed, text: str) -> None:
    if ddp.is_main:
        print(f"igev train: warning: {text}", file=sys.stderr)


def _load_backbone(model: nn.Module, spec: str, ddp: Distributed) -> str:
    """``--pretrained-backbone SPEC``: timm's ImageNet weights (``timm``) or a saved timm state dict (a path)
    into ``model``'s MobileNetV2 (:func:`igevpp.load_pretrained_backbone`); returns the start line's note.

    Under torchrun, rank 0 resolves ``timm`` first (timm downloads the weights into its cache) and the others
    after it, from the cache.

    Raises:
        TrainError: timm is missing, no such file, a file that is not such a state dict, or a mismatch.
    """
    from ..pretrained import load_pretrained_backbone, pretrained_backbone_source

    ordered = ddp.enabled and spec == "timm"
    if ordered and not ddp.is_main:
        dist.barrier()  # rank 0 has the weights
    try:
        report = load_pretrained_backbone(model, pretrained_backbone_source(spec))
    except (OSError, ValueError, ImportError) as error:  # a file that is no state dict is a ValueError
        raise TrainError(f"--pretrained-backbone {spec}: {error}") from None
    finally:
        if ordered and ddp.is_main:
            dist.barrier()  # reached on failure too, so the others do not wait for ever
    return (f"{report.loaded} tensors from {spec}" + (f" ({len(report.ignored)} of its entries unused: timm's "
                                                       f"classifier head and the stages the network does not build)"
                                                       if report.ignored else ""))


def _batchnorm_note(core: nn.Module, batch: int) -> Optional[str]:
    """Which batch the BatchNorms that train (not frozen by ``freeze_bn``) normalise over, against the
    official's; ``None`` when none trains (IGEV++)."""
    training = [m for m in core.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm) and m.training]
    if not training:
        return None
    kinds = "/".join(sorted({type(m).__name__ for m in training}))
    # the official scripts train with nn.DataParallel on 2 GPUs (CUDA_VISIBLE_DEVICES='0,1'), which splits
    # the batch of 8 in two; DDP, like DataParallel's replicas, normalises each process's batch on its own
    return (f"its {len(training)} train-mode {kinds} layers normalise over each process's batch of {batch} "
            f"samples, the official's over 4 (nn.DataParallel on 2 GPUs, batch 8)"
            + (", as here" if batch == 4 else "; to match it: torchrun --nproc_per_node 2 ... --batch-size 4"))


def _check_memory(core: nn.Module, args, official: TrainDefaults, limits, device: torch.device,
                  ddp: Distributed) -> str:
    """The start line's memory note; refuses (or with ``--ignore-memory-check`` warns) when it won't fit."""
    estimate = memory.estimate_step_memory(core, args.batch_size, args.image_size, args.train_iters,
                                           official.init_weights, limits, args.precision, device)
    available, where = memory.available_memory(device, ddp.local_world_size if device.type == "cpu" else 1)
    needs = f"a step needs {memory.describe(estimate)} per process; {where}"
    if available is not None and estimate.total > available:
        advice = ("lower --batch-size, --image-size or --train-iters"
                  + (", or use a GPU" if device.type == "cpu" else "") + " (the README's smoke run fits a laptop)")
        if not args.ignore_memory_check:
            raise TrainError(f"these settings will not fit: {needs}; {advice}, or pass --ignore-memory-check to "
                             f"try anyway")
        _warn(ddp, f"these settings may not fit: {needs}; starting anyway (--ignore-memory-check)")
    return needs


def train(args, stream=None) -> dict:
    """Trains as ``args`` says, in this process (one rank of a ``torchrun`` launch, or alone).

    Args:
        args: The namespace of a parser given :func:`igevpp.training.add_train_arguments`.
        stream: Where rank 0 prints its progress (default ``sys.stdout``).

    Returns:
        dict: ``step`` (the last step done), ``history`` (one record per progress line: ``step``,
        ``loss``, ``epe``, ``1px``, ``3px``, ``5px``, ``lr``, ``skipped``, ``it_s``), ``validation`` (one
        record per validation: ``step`` and the metrics of :func:`igevpp.metrics.MetricAccumulator.summary`),
        ``skipped`` (non-finite steps, a resumed state's included), ``weights`` (the final weights file, or
        ``None`` when stopped early), ``state`` (the training state file) and ``curves`` (the JSON-lines file).

    Raises:
        TrainError: A setting or checkpoint cannot be used, the step will not fit the device's memory, or
            too many non-finite steps in a row.
    """
    ddp = Distributed.from_env()
    official = OFFICIAL[args.model]
    args.image_size = tuple(args.image_size or official.image_size)
    args.name = args.name or checkpoint_name(args.model)
    device = select_device(args.device, ddp)
    if args.precision == "auto":
        args.precision = "float16" if device.type == "cuda" else "float32"
    check_args(args)
    try:  # every process: they all stop at once, before the process group and the model
        check_output_path(args.logdir, "--logdir", folder=True)
    except UsageError as error:
        raise TrainError(str(error)) from None
    if args.workers is None:
        args.workers = data.default_workers(ddp)
    limits = loss_limits(args.model, args.dataset, args.gt_limits, args.stage, args.max_disp)
    if limits.note:
        _warn(ddp, limits.note)
    stop = args.stop_at or args.num_steps

    own_group = ddp.enabled and not dist.is_initialized()
    if own_group:
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    curves = progress = None
    try:
        full_dataset = data.build_dataset(args)  # first: a wrong --data-root is said before any work
        state_path = checkpoint.state_path(args.logdir, args.name)
        resume_path = args.resume or state_path  # a bare --resume: this run's own state
        saved_state = checkpoint.read_state(resume_path, args) if args.resume is not None else None
        torch.manual_seed(args.seed)
        model = build_model(args).to(device)
        backbone_note = None
        if args.pretrained_backbone is not None:
            backbone_note = _load_backbone(model, args.pretrained_backbone, ddp)
        elif args.restore_ckpt:
            from ..checkpoint import load_checkpoint
            try:
                load_checkpoint(model, args.restore_ckpt)
            except (OSError, ValueError) as error:
                raise TrainError(f"--restore-ckpt: {error}") from None
        elif ddp.is_main:
            print(RANDOM_BACKBONE_WARNING, file=sys.stderr)
        optimizer, scheduler = build_optimizer(model, args.lr, args.wdecay, args.num_steps)
        scaler = torch.amp.GradScaler(device.type, enabled=args.precision == "float16")
        resumed = checkpoint.Resumed(0, True, 0)
        if saved_state is not None:
            resumed = checkpoint.load_state(resume_path, saved_state, model, optimizer, scheduler, scaler, args,
                                            ddp.world_size)
            saved_state = None  # frees the file's tensors: the pieces hold copies
            if resumed.step >= stop:
                raise TrainError(f"--resume: the state is at step {resumed.step}, nothing left to do up to step {stop}")
            if not resumed.same_batches:
                _warn(ddp, "the state ran with another number of processes or batch size; the data order restarts "
                           "at the beginning of its epoch")
        step = resumed.step

        core = model
        model.train()
        core.freeze_bn()  # the official keeps BatchNorm frozen
        memory_note = _check_memory(core, args, official, limits, device, ddp)

        dataset, holdout = data.split_holdout(full_dataset, args.val_holdout)
        validation = build_validation(args, full_dataset, holdout, limits.max_disp)
        loader, steps_per_epoch = data.training_loader(dataset, args, ddp, device)
        sampler = loader.sampler

        if ddp.enabled:  # static graph: RT-IGEV has parameters no output uses, the same ones every step
            model = nn.parallel.DistributedDataParallel(
                core, device_ids=[device.index] if device.type == "cuda" else None, static_graph=True)

        if ddp.is_main:  # check_output_path made the logdir
            curves = CurveLog(args.logdir, args.name, step)
        guard = NonFiniteSteps(args.max_nonfinite_steps, core, device, resumed.skipped)
        progress = Progress(args.num_steps, stop, step, args.log_every, ddp, guard, stream, curves)
        if curves is not None and curves.note:
            _warn(ddp, curves.note)
        count = sum(p.numel() for p in core.parameters())
        progress.message(f"igev train: {args.model} ({count:,} parameters, backend {args.backend}) on "
                         f"{ddp.world_size} x {device.type}, {args.precision}; {len(dataset)} samples "
                         f"({args.dataset}, {args.workers} data workers), batch {ddp.world_size} x "
                         f"{args.batch_size}, {args.image_size[0]}x{args.image_size[1]}, {args.train_iters} GRU "
                         f"iteration(s); steps {step + 1}..{stop} of {args.num_steps}")
        describe = getattr(full_dataset, "describe", None)  # igevpp.datasets' sets say what they hold
        if describe is not None:
            for line in describe().splitlines():
                progress.message(f"igev train: data: {line}")
        if backbone_note:
            progress.message(f"igev train: backbone: {backbone_note}")
        progress.message(f"igev train: loss limits: {limits.branch} "
                         f"({describe_limits(limits.init_max_disps, limits.max_disp)})")
        batchnorm = _batchnorm_note(core, args.batch_size)
        if batchnorm:
            progress.message(f"igev train: BatchNorm: {batchnorm}")
        progress.message(f"igev train: memory: {memory_note}")
        if args.resume is not None:
            progress.message(f"igev train: resumed from step {step} ({resume_path})")

        epoch, done = divmod(step, steps_per_epoch)
        sampler.set_epoch(epoch, skip=done * args.batch_size if resumed.same_batches else 0)
        parameters = list(model.parameters())
        weights_path, validations, began, loss = None, [], time.perf_counter(), None
        last_saved = resume_path if args.resume is not None else None
        while step < stop:
            for batch in loader:
                batch = [t.to(device, non_blocking=True) for t in batch]
                optimizer.zero_grad(set_to_none=True)
                guard.begin()
                with training_convolutions(device.type, args.precision):
                    loss, metrics = forward_loss(model, batch, args.train_iters, official.init_weights, limits)
                    scaler.scale(loss).backward()
                skipped = optimizer_step(parameters, optimizer, scheduler, scaler, args.grad_clip)
                guard.update(skipped)
                step += 1
                progress.update(step, loss, metrics, scheduler.get_last_lr()[0])
                if step % args.max_nonfinite_steps == 0 or step == stop:
                    guard.check(step, last_saved)

                if ddp.is_main and (step % args.save_every == 0 or step == stop):
                    saved = []
                    if step % args.save_every == 0:
                        saved.append(checkpoint.weights_path(args.logdir, args.name, step))
                    if step == args.num_steps:
                        weights_path = checkpoint.weights_path(args.logdir, args.name)
                        saved.append(weights_path)
                    for path in saved:
                        checkpoint.save_weights(core, path)
                    checkpoint.save_state(state_path, step, core, optimizer, scheduler, scaler, args,
                                          ddp.world_size, guard.total())
                    last_saved = state_path
                    pruned = checkpoint.prune_weights(args.logdir, args.name, args.keep_last) if args.keep_last else []
                    progress.message(f"igev train: step {step}: saved {', '.join(saved + [state_path])}"
                                     + (f"; removed {', '.join(pruned)} (--keep-last {args.keep_last})" if pruned
                                        else ""))
                if validation is not None and step % args.validate_every == 0:
                    summary = validation.run(core, args.valid_iters, ddp)
                    model.train()
                    core.freeze_bn()
                    validations.append(dict(summary, step=step))
                    if curves is not None:
                        curves.write("val", step, summary)
                    progress.message(f"igev train: step {step}: validation on {validation.label}: " + ", ".join(
                        f"{metric_label(k)} {summary[k]:.4f}" for k in validation.reported))
                if step == stop:
                    break
            epoch += 1
            sampler.set_epoch(epoch)
        if ddp.enabled:
            dist.barrier()  # rank 0's files are written before any process returns
        skipped_total = guard.total()
        progress.message(f"igev train: done: steps {resumed.step + 1}..{step} ({step - resumed.step} steps, "
                         f"{skipped_total} skipped) in {time.perf_counter() - began:.1f} s, final loss "
                         f"{loss.item():.4f}; checkpoint {weights_path or state_path}")
        return {"step": step, "history": progress.history, "validation": validations, "skipped": skipped_total,
                "weights": weights_path, "state": state_path, "curves": curves.path if curves else None}
    finally:
        if progress is not None:
            progress.close()
        if curves is not None:
            curves.close()
        if own_group:
            dist.destroy_process_group()
