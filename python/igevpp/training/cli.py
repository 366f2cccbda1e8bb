"""``igev train``'s options (also ``python -m igevpp.train``), their checks, and the command itself."""

import argparse
import inspect
import math
import sys

from ..datasets import MIX_STAGES, mix_folders
from ..evaluate import DATASETS as EVAL_DATASETS
from ..registry import DEFAULT_MODEL, MODEL_NAMES, MODELS
from .recipe import OFFICIAL, PRECISIONS, TrainError, checkpoint_name, multi_level

# The networks build their cost volumes at 1/4 resolution (max_disp // 4 disparity bins) and aggregate them
# in hourglasses that halve the depth three times and concatenate the halves back: the depths must be
# multiples of 8 for the halves to line up. IGEV++'s large-range volume is its patch1 (stride 4) of them all.
VOLUME_SCALE, HOURGLASS_MULTIPLE, LARGE_RANGE_PATCH = 4, 8, 4


def _per_recipe(describe) -> str:
    """``A for igev++, B for rt-igev, ...`` from the official recipes (:data:`OFFICIAL`), for the help texts."""
    return ", ".join(f"{describe(official)} for {name}" for name, official in OFFICIAL.items())


def _gt_limits_help() -> str:
    """Each model's loss bounds per ``--gt-limits`` branch, from the registry, models of one text together."""
    def bounds(init, last):
        if set(init) == {last}:
            return f"{last:g}"
        return f"{'/'.join(f'{x:g}' for x in init)} for the initial disparities and {last:g} for the iterations"

    texts = {}
    for name, official in OFFICIAL.items():
        branches = {branch: bounds(*limits) for branch, limits in official.gt_limits.items()}
        if official.loss_bound_is_max_disp:  # the loss takes --max-disp (igevpp.training.loss.loss_limits)
            branches = {branch: f"--max-disp ({bound} by default)" for branch, bound in branches.items()}
        text = (f"{next(iter(branches.values()))} in both" if len(set(branches.values())) == 1 else
                ", ".join(f"{branch} {bound}" for branch, bound in branches.items()))
        texts.setdefault(text, []).append(name)
    return "; ".join(f"{', '.join(names)}: {text}" for text, names in texts.items())


def _large_range_bins(model: str):
    """The bins IGEV++'s large-range regression takes, ``l_disp_range // l_disp_interval`` (the constructor's
    defaults: ``igev train`` has no option for them); ``None`` for the networks of one volume."""
    parameters = inspect.signature(MODELS[model].cls).parameters
    if "l_disp_range" not in parameters:
        return None
    return parameters["l_disp_range"].default // parameters["l_disp_interval"].default


def check_max_disp(model: str, max_disp: int) -> None:
    """``--max-disp``: what ``model``'s volumes can be built with.

    Raises:
        TrainError: RT-IGEV, IGEV-Stereo: ``max_disp // 4`` is no positive multiple of 8 (the hourglass's
            halves would not line up). IGEV++: its large-range volume would not have the bins of its
            regression (``max_disp // 16 != 48``, i.e. other than 768 to 783).
    """
    large = _large_range_bins(model)
    if large is not None:
        fold = VOLUME_SCALE * LARGE_RANGE_PATCH
        if max_disp // fold != large:
            raise TrainError(f"--max-disp must be {fold * large} for {model} (its large-range volume has max_disp "
                             f"// {fold} bins, which must be the {large} of its l_disp_range; {fold * large} to "
                             f"{fold * large + fold - 1} give the same network), got {max_disp}")
    elif max_disp // VOLUME_SCALE < HOURGLASS_MULTIPLE or max_disp // VOLUME_SCALE % HOURGLASS_MULTIPLE:
        raise TrainError(f"--max-disp must have max_disp // {VOLUME_SCALE} (the cost volume's bins) a positive "
                         f"multiple of {HOURGLASS_MULTIPLE} for {model} (its hourglass halves the volume three "
                         f"times), e.g. {VOLUME_SCALE * HOURGLASS_MULTIPLE}, 64 or 192; got {max_disp}")


def add_train_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds ``igev train``'s options to ``parser`` (the official scripts' names work too, e.g.
    ``--batch_size``) and returns it."""
    from .data import DATASETS
    from .validation import VALID_ITERS

    model = parser.add_argument_group("model")
    model.add_argument("--model", choices=MODEL_NAMES, default=DEFAULT_MODEL, help=f"network (default {DEFAULT_MODEL})")
    model.add_argument("--backend", choices=["native", "reference"], default="native",
                       help="igev_ext ops or their pure-torch references (default native)")
    model.add_argument("--max-disp", "--max_disp", type=int, default=None, metavar="D",
                       help="the network's disparity range (default: the model's, 768 for igev++, 192 for the "
                            f"others); igev++ takes 768 (its large range is fixed), the others multiples of "
                            f"{VOLUME_SCALE * HOURGLASS_MULTIPLE} (max_disp // {VOLUME_SCALE} a multiple of "
                            f"{HOURGLASS_MULTIPLE}, for the hourglass)")
    model.add_argument("--hidden-dims", "--hidden_dims", "--hidden_dim", type=int, nargs="+", default=None,
                       metavar="N", help="GRU hidden dims (igev++, igev-stereo: three; rt-igev: one; default: the "
                                         "model's)")
    model.add_argument("--n-gru-layers", "--n_gru_layers", type=int, default=None, metavar="N",
                       help="GRU levels of igev++ and igev-stereo, 1 to 3 (default 3)")
    model.add_argument("--restore-ckpt", "--restore_ckpt", metavar="PATH",
                       help="start from these weights (an official .pth or ours; not the optimizer state)")
    model.add_argument("--pretrained-backbone", metavar="timm|PATH",
                       help="start the MobileNetV2 backbone from ImageNet weights, as the official: timm (timm's "
                            "mobilenetv2_100, downloaded by timm: pip install .[timm]) or PATH (a saved timm "
                            "mobilenetv2_100 state dict, .pth or .safetensors); default: random weights, said so")

    data = parser.add_argument_group("data")
    data.add_argument("--dataset", choices=sorted(DATASETS), default="synthetic",
                      help="synthetic: procedural textured layers (smoke runs; the default); folder: --data-root "
                           "holding left/NAME.png, right/NAME.png and disp/NAME.pfm (or a KITTI disparity .png); "
                           "the official sets in their published layouts under --data-root, with the official "
                           "augmentation (igevpp.datasets, pip install .[datasets]): sceneflow, kitti (2012/ and "
                           "2015/), kitti2012, kitti2015, middlebury (2014/ and MiddEval3/), middlebury2014, "
                           "middeval3, eth3d, vkitti2, and mix (--stage)")
    data.add_argument("--data-root", metavar="DIR", help="the folder of --dataset (all but synthetic)")
    data.add_argument("--stage", choices=list(MIX_STAGES), default=None,
                      help="the official mixture of --dataset mix (its parts below --data-root/: "
                           + ", ".join(mix_folders()) + ")")
    data.add_argument("--image-size", "--image_size", type=int, nargs=2, metavar=("H", "W"), default=None,
                      help="random crop, multiples of 32 (default: the official script's, "
                           + _per_recipe(lambda official: " ".join(map(str, official.image_size))) + ")")
    data.add_argument("--spatial-scale", "--spatial_scale", type=float, nargs=2, metavar=("LO", "HI"), default=None,
                      help="the official sets' random scale 2**U(LO, HI) (default: --model's script's, "
                           + _per_recipe(lambda official: " ".join(f"{v:g}" for v in official.spatial_scale)) + ")")
    data.add_argument("--saturation-range", "--saturation_range", type=float, nargs=2, metavar=("LO", "HI"),
                      default=None, help="the official sets' colour jitter saturation (default 0 1.4, the official)")
    data.add_argument("--img-gamma", "--img_gamma", type=float, nargs=4, default=None,
                      metavar=("GAMMA_LO", "GAMMA_HI", "GAIN_LO", "GAIN_HI"),
                      help="the official sets' random gamma (default: none, as the official)")
    data.add_argument("--noyjitter", action="store_true",
                      help="no y-jitter of Scene Flow's right views (imperfect rectification; on by default, "
                           "as the official)")
    data.add_argument("--sparse-yjitter", action="store_true",
                      help="y-jitter the sparse sets' right views too (KITTI, Middlebury, ETH3D; the official "
                           "sparse augmentor never does)")
    data.add_argument("--synthetic-length", type=int, default=10000, metavar="N",
                      help="synthetic samples per epoch (default %(default)s)")
    data.add_argument("--synthetic-max-disp", type=float, default=64.0, metavar="D",
                      help="largest synthetic disparity in pixels (default %(default)s)")
    data.add_argument("--workers", type=int, default=None, metavar="N",
                      help="DataLoader worker processes per training process (default: the CPU cores this "
                           "process may use, shared among this machine's training processes)")

    optim = parser.add_argument_group("optimisation (defaults: the official)")
    optim.add_argument("--batch-size", "--batch_size", type=int, default=8, metavar="N",
                       help="batch per process; the global batch is this times the processes (default %(default)s)")
    optim.add_argument("--lr", type=float, default=2e-4, help="peak one-cycle learning rate (default %(default)s)")
    optim.add_argument("--wdecay", type=float, default=1e-5, help="AdamW weight decay (default %(default)s)")
    optim.add_argument("--num-steps", "--num_steps", type=int, default=200000, metavar="N",
                       help="length of the schedule (default %(default)s)")
    optim.add_argument("--train-iters", "--train_iters", type=int, default=22, metavar="N",
                       help="GRU iterations per forward (default %(default)s)")
    optim.add_argument("--grad-clip", type=float, default=1.0, metavar="NORM",
                       help="gradient norm clip, > 0 (default %(default)s)")
    optim.add_argument("--gt-limits", choices=["sceneflow", "kitti"], default=None,
                       help="override the loss's ground-truth bounds, which follow --dataset as in the official "
                            "script: sceneflow or kitti (the official's for KITTI and ETH3D), in px: "
                            + _gt_limits_help())
    optim.add_argument("--precision", "--precision_dtype", choices=("auto",) + PRECISIONS, default="auto",
                       help="autocast dtype (default auto: float16 on CUDA as the official, float32 on CPU)")
    optim.add_argument("--seed", type=int, default=666, help="seed of the weights and the data order (default 666)")
    optim.add_argument("--max-nonfinite-steps", type=int, default=20, metavar="N",
                       help="stop after N steps in a row with non-finite loss or gradients (each is skipped, "
                            "weights and optimizer state untouched; default %(default)s)")

    val = parser.add_argument_group("validation")
    val.add_argument("--validate-every", type=int, default=0, metavar="N",
                     help="validate every N steps (default: never), on --val-holdout or --val-dataset")
    val.add_argument("--val-holdout", type=int, default=0, metavar="N",
                     help="hold the last N samples of the training set out of training, to validate on")
    val.add_argument("--val-dataset", choices=EVAL_DATASETS, default=None,
                     help="validate on this igev eval set (official masks and averaging) under --val-root")
    val.add_argument("--val-root", metavar="DIR", help="the folder of --val-dataset (as igev eval --root)")
    val.add_argument("--val-limit", type=int, default=None, metavar="N", help="only the first N pairs of --val-dataset")
    val.add_argument("--valid-iters", "--valid_iters", type=int, default=VALID_ITERS, metavar="N",
                     help="GRU iterations when validating (default %(default)s, the official's)")

    run = parser.add_argument_group("run")
    run.add_argument("--device", default="auto",
                     help="auto (cuda when available), cpu, cuda (under torchrun: GPU LOCAL_RANK) or cuda:N")
    run.add_argument("--name", default=None,
                     help="experiment name, in the file names (default: the official script's, or the model's where "
                          "two official scripts share one: "
                          + ", ".join(f"{checkpoint_name(m)} for {m}" for m in MODEL_NAMES) + ")")
    run.add_argument("--logdir", default="./checkpoints", metavar="DIR",
                     help="folder of the checkpoints and the curves (TensorBoard events, NAME_curves.jsonl; "
                          "default %(default)s)")
    run.add_argument("--save-every", type=int, default=10000, metavar="N",
                     help="save weights and the training state every N steps (default %(default)s)")
    run.add_argument("--keep-last", type=int, default=None, metavar="N",
                     help="keep only the N newest numbered weights STEP_NAME.pth (default: all)")
    run.add_argument("--log-every", type=int, default=100, metavar="N",
                     help="print a progress line and log the curves every N steps (default %(default)s)")
    run.add_argument("--resume", nargs="?", const="", default=None, metavar="STATE",
                     help="continue from a training state (default: LOGDIR/NAME_state.pth)")
    run.add_argument("--stop-at", type=int, default=None, metavar="STEP",
                     help="end this run after STEP steps, resumable (for time-limited jobs)")
    run.add_argument("--ignore-memory-check", action="store_true",
                     help="start even when the estimated step memory exceeds the device's (warns instead)")
    return parser


def check_args(args) -> None:
    """Refuses settings that cannot work, naming the option and what it takes.

    Raises:
        TrainError: The first such setting.
    """
    for name in ("batch_size", "num_steps", "train_iters", "save_every", "log_every", "synthetic_length",
                 "max_nonfinite_steps", "valid_iters"):
        if getattr(args, name) < 1:
            raise TrainError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    for name in ("workers", "validate_every", "val_holdout"):
        if getattr(args, name) is not None and getattr(args, name) < 0:
            raise TrainError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    for name in ("keep_last", "val_limit"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise TrainError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    # torch.optim refuses a bad --lr or --wdecay only once the model is built, and a --grad-clip <= 0 or NaN
    # runs: it zeroes, flips (training ascends) or poisons every gradient
    if not (math.isfinite(args.lr) and args.lr > 0):
        raise TrainError(f"--lr must be > 0 and finite, got {args.lr:g}")
    if not (math.isfinite(args.wdecay) and args.wdecay >= 0):
        raise TrainError(f"--wdecay must be >= 0 and finite, got {args.wdecay:g}")
    if not args.grad_clip > 0:  # NaN fails this too; inf passes: a bound no norm reaches, it clips nothing
        raise TrainError(f"--grad-clip must be > 0, got {args.grad_clip:g}")
    if args.max_disp is not None:
        check_max_disp(args.model, args.max_disp)
    height, width = args.image_size
    if height < 32 or width < 32 or height % 32 or width % 32:
        raise TrainError(f"--image-size must be multiples of 32 (the networks need it), got {height} {width}")
    if args.stop_at is not None and not 1 <= args.stop_at <= args.num_steps:
        raise TrainError(f"--stop-at must be in [1, --num-steps={args.num_steps}], got {args.stop_at}")
    if args.n_gru_layers is not None and not multi_level(args.model):
        raise TrainError(f"--n-gru-layers is an option of the multi-level GRU networks "
                         f"({', '.join(m for m in MODEL_NAMES if multi_level(m))}); {args.model} has one GRU")
    if args.dataset == "mix" and args.stage is None:
        raise TrainError("--dataset mix needs --stage (one of the official mixtures: "
                         + ", ".join(MIX_STAGES) + ")")
    if args.stage is not None and args.dataset != "mix":
        raise TrainError(f"--stage goes with --dataset mix, not --dataset {args.dataset}")
    augmentation = [f"--{name.replace('_', '-')}" for name in ("spatial_scale", "saturation_range", "img_gamma")
                    if getattr(args, name) is not None] + [f"--{name.replace('_', '-')}" for name in
                                                          ("noyjitter", "sparse_yjitter") if getattr(args, name)]
    if augmentation and args.dataset in ("synthetic", "folder"):
        raise TrainError(f"{' '.join(augmentation)}: the official augmentation is for the official sets "
                         f"(igevpp.datasets); --dataset {args.dataset} is not augmented")
    for name in ("spatial_scale", "saturation_range"):
        value = getattr(args, name)
        if value is not None and not value[0] <= value[1]:
            raise TrainError(f"--{name.replace('_', '-')} must be LO HI with LO <= HI, got {value[0]:g} {value[1]:g}")
    if args.saturation_range is not None and args.saturation_range[0] < 0:
        raise TrainError(f"--saturation-range must be >= 0, got {args.saturation_range[0]:g}")
    if args.img_gamma is not None and not (0 < args.img_gamma[0] <= args.img_gamma[1]
                                           and 0 < args.img_gamma[2] <= args.img_gamma[3]):
        raise TrainError("--img-gamma must be GAMMA_LO GAMMA_HI GAIN_LO GAIN_HI, positive, each LO <= HI, got "
                         + " ".join(f"{v:g}" for v in args.img_gamma))
    if args.pretrained_backbone is not None and args.restore_ckpt:
        raise TrainError("--pretrained-backbone and --restore-ckpt: the checkpoint replaces every weight, the "
                         "backbone's too; pass one of them")
    if args.validate_every:
        if bool(args.val_holdout) == bool(args.val_dataset):
            raise TrainError("--validate-every needs one validation set: --val-holdout N (the last N training "
                             "samples, left out of training) or --val-dataset NAME --val-root DIR")
        if args.val_dataset and not args.val_root:
            raise TrainError(f"--val-dataset {args.val_dataset} needs --val-root DIR")
    elif args.val_holdout or args.val_dataset:
        raise TrainError("--val-holdout and --val-dataset need --validate-every N")


def run_train(args) -> int:
    """``igev train``: trains and returns the exit status (2 for an unusable setting, with the reason
    on stderr)."""
    from .loop import train

    try:
        train(args)
    except TrainError as error:
        print(f"igev train: error: {error}", file=sys.stderr)
        return 2
    return 0


def main(argv=None) -> int:
    """``python -m igevpp.train`` (and ``torchrun ... -m igevpp.train``)."""
    parser = argparse.ArgumentParser(prog="python -m igevpp.train",
                                     description="Train IGEV++, RT-IGEV or IGEV-Stereo with the official recipe.")
    return run_train(add_train_arguments(parser).parse_args(argv))
