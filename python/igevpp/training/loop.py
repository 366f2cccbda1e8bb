"""The training loop of ``igev train``: :func:`train`."""

import os
import sys

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler

from .checkpoint import load_state, save_state, save_weights
from .cli import check_args
from .data import ResumableSampler, build_dataset
from .distributed import Distributed, select_device
from .logs import Progress
from .loss import loss_limits, sequence_loss
from .recipe import OFFICIAL, TrainError, build_model, build_optimizer, training_convolutions


def train(args, stream=None) -> dict:
    """Trains as ``args`` says, in this process (one rank of a ``torchrun`` launch, or alone).

    Args:
        args: The namespace of a parser given :func:`igevpp.training.add_train_arguments`.
        stream: Where rank 0 prints its progress (default ``sys.stdout``).

    Returns:
        dict: ``step`` (the last step done), ``history`` (one record per progress line: ``step``,
        ``loss``, ``epe``, ``1px``, ``3px``, ``5px``, ``lr``, ``it_s``), ``weights`` (the final
        weights file, or ``None`` when stopped early) and ``state`` (the training state file).

    Raises:
        TrainError: A setting or checkpoint cannot be used.
    """
    ddp = Distributed.from_env()
    official = OFFICIAL[args.model]
    args.image_size = tuple(args.image_size or official["image_size"])
    args.name = args.name or official["name"]
    device = select_device(args.device, ddp)
    if args.precision == "auto":
        args.precision = "float16" if device.type == "cuda" else "float32"
    check_args(args)
    limits = loss_limits(args.model, args.dataset, args.gt_limits)
    if limits.note and ddp.is_main:
        print(f"igev train: warning: {limits.note}", file=sys.stderr)
    stop = args.stop_at or args.num_steps

    own_group = ddp.enabled and not dist.is_initialized()
    if own_group:
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    try:
        torch.manual_seed(args.seed)
        model = build_model(args).to(device)
        if args.restore_ckpt:
            from ..checkpoint import load_checkpoint
            try:
                load_checkpoint(model, args.restore_ckpt)
            except (OSError, ValueError) as error:
                raise TrainError(f"--restore-ckpt: {error}") from None
        optimizer, scheduler = build_optimizer(model, args.lr, args.wdecay, args.num_steps)
        scaler = torch.amp.GradScaler(device.type, enabled=args.precision == "float16")
        state_path = os.path.join(args.logdir, f"{args.name}_state.pth")
        step, same_batches = 0, True
        if args.resume is not None:
            step, same_batches = load_state(args.resume or state_path, model, optimizer, scheduler, scaler, args,
                                            ddp.world_size)
            if step >= stop:
                raise TrainError(f"--resume: the state is at step {step}, nothing left to do up to step {stop}")
            if not same_batches and ddp.is_main:
                print("igev train: warning: the state ran with another number of processes or batch size; the data "
                      "order restarts at the beginning of its epoch", file=sys.stderr)

        try:
            dataset = build_dataset(args)
        except (OSError, ValueError) as error:
            raise TrainError(str(error)) from None
        sampler = ResumableSampler(DistributedSampler(dataset, num_replicas=ddp.world_size, rank=ddp.rank,
                                                       shuffle=True, seed=args.seed, drop_last=True))
        loader = DataLoader(dataset, batch_size=args.batch_size, sampler=sampler, num_workers=args.workers,
                            pin_memory=device.type == "cuda", drop_last=True)
        steps_per_epoch = len(sampler.sampler) // args.batch_size
        if steps_per_epoch == 0:
            raise TrainError(f"the dataset has {len(dataset)} samples, fewer than {ddp.world_size} process(es) x "
                             f"batch {args.batch_size}")

        core = model
        if ddp.enabled:  # static graph: RT-IGEV has parameters no output uses, the same ones every step
            model = nn.parallel.DistributedDataParallel(
                core, device_ids=[device.index] if device.type == "cuda" else None, static_graph=True)
        model.train()
        core.freeze_bn()  # the official keeps BatchNorm frozen

        progress = Progress(args.num_steps, stop, step, args.log_every, ddp, stream)
        if ddp.is_main:
            os.makedirs(args.logdir, exist_ok=True)
        parameters = sum(p.numel() for p in core.parameters())
        progress.message(f"igev train: {args.model} ({parameters:,} parameters, backend {args.backend}) on "
                         f"{ddp.world_size} x {device.type}, {args.precision}; {len(dataset)} samples "
                         f"({args.dataset}), batch {ddp.world_size} x {args.batch_size}, "
                         f"{args.image_size[0]}x{args.image_size[1]}, {args.train_iters} GRU iteration(s); loss limits "
                         f"{limits.branch}; steps "
                         f"{step + 1}..{stop} of {args.num_steps}")

        epoch, done = divmod(step, steps_per_epoch)
        sampler.set_epoch(epoch, skip=done * args.batch_size if same_batches else 0)
        weights_path = None
        while step < stop:
            for image1, image2, disp_gt, valid in loader:
                image1, image2, disp_gt, valid = (t.to(device, non_blocking=True)
                                                  for t in (image1, image2, disp_gt, valid))
                optimizer.zero_grad(set_to_none=True)
                with training_convolutions(device.type, args.precision):
                    init_disps, iter_preds = model(image1, image2, iters=args.train_iters)
                    loss, metrics = sequence_loss(init_disps, iter_preds, disp_gt, valid, official["init_weights"],
                                                  limits.init_max_disps, limits.max_disp)
                    scaler.scale(loss).backward()
                scaler.unscale_(optimizer)
                nn.utils.clip_grad_norm_(model.parameters(), args.grad_clip)
                scaler.step(optimizer)
                scheduler.step()
                scaler.update()
                step += 1
                progress.update(step, loss, metrics, scheduler.get_last_lr()[0])

                if ddp.is_main and (step % args.save_every == 0 or step == stop):
                    saved = []
                    if step % args.save_every == 0:
                        saved.append(os.path.join(args.logdir, f"{step}_{args.name}.pth"))
                    if step == args.num_steps:
                        weights_path = os.path.join(args.logdir, f"{args.name}.pth")
                        saved.append(weights_path)
                    for path in saved:
                        save_weights(core, path)
                    save_state(state_path, step, core, optimizer, scheduler, scaler, args, ddp.world_size)
                    progress.message(f"igev train: step {step}: saved {', '.join(saved + [state_path])}")
                if step == stop:
                    break
            epoch += 1
            sampler.set_epoch(epoch)
        if ddp.enabled:
            dist.barrier()  # rank 0's files are written before any process returns
        return {"step": step, "history": progress.history, "weights": weights_path, "state": state_path}
    finally:
        if own_group:
            dist.destroy_process_group()
