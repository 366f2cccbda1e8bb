"""``igev train``: the official IGEV++ / RT-IGEV / IGEV-Stereo training recipe (gangweix/IGEV-plusplus
``train_stereo.py``, ``train_stereo_rt.py``; gangweix/IGEV ``IGEV-Stereo/train_stereo.py``) on the igev_ext
networks, the per-model settings from :mod:`igevpp.registry`.

The recipe, as the official:

- Loss (:func:`sequence_loss`): smooth-L1 on the upsampled initial disparities (IGEV++: the small,
  medium and large range ones weighted 1.0, 0.5, 0.2; RT-IGEV, IGEV-Stereo: the one initial disparity,
  weight 1.0)
  plus the L1 loss of every iteration's prediction ``i`` of ``n`` weighted
  ``(gamma ** (15 / (n - 1))) ** (n - i - 1)``, ``gamma = 0.9``. Pixels count where ``valid >= 0.5``
  and ``|gt|`` is below a limit that follows the dataset as in the official script
  (:func:`loss_limits`, :data:`DATASET_GT_LIMITS`): IGEV++ 192 / 384 / 700 px for the three initial
  disparities and 700 px for the iterations (Scene Flow, Middlebury and other sets) or 192 px everywhere
  (KITTI, ETH3D); RT-IGEV and IGEV-Stereo 192 px everywhere. ``--gt-limits`` overrides it.
- AdamW (``lr`` 2e-4, ``weight_decay`` 1e-5, ``eps`` 1e-8); OneCycleLR over ``num_steps + 100``
  steps (``pct_start`` 0.01, linear annealing, no momentum cycling), stepped after every optimizer
  step; gradient norm clipped to 1.0 after unscaling; BatchNorm2d layers frozen (eval mode).
- Mixed precision as the official's ``mixed_precision`` / ``precision_dtype`` (the network
  autocasts its convolutional parts; the loss is fp32), a GradScaler for float16. On the CPU, bfloat16
  steps run torch's own convolutions instead of oneDNN's (:func:`training_convolutions`).
- Defaults: batch 8, 200000 steps, 22 iterations, crops 256x768 (IGEV++) / 320x768 (RT-IGEV) / 320x736
  (IGEV-Stereo), seed 666, weights saved every 10000 steps as ``{step}_{name}.pth`` and at the end as
  ``{name}.pth`` (the official names but where two collide: :func:`igevpp.training.recipe.checkpoint_name`),
  with ``nn.DataParallel``'s ``module.`` prefix as the official (so the official scripts and
  :func:`igevpp.load_checkpoint` load them); curves in TensorBoard event files in ``--logdir``.

Beyond the official script: a step with non-finite gradients is skipped in every precision, as the
official's GradScaler (always enabled there) skips it on CUDA, but decided on the device instead of by a
host sync, on the CPU too, with RT-IGEV's BatchNorm statistics restored, and counted;
``--max-nonfinite-steps`` in a row stop the run (:mod:`igevpp.training.step`). ``--resume`` (model, optimizer, scheduler,
GradScaler and step, saved to ``{name}_state.pth`` at every checkpoint; the data order continues where it
stopped), ``--stop-at`` (end a run early, resumable), ``--keep-last``, the curves also in
``{name}_curves.jsonl``, validation on held-out training samples or an ``igev eval`` set
(``--validate-every``), a memory estimate that refuses settings the device cannot hold
(:mod:`igevpp.training.memory`), multi-process training through ``torch.distributed`` (launch with
``torchrun``; DDP, gloo on CPU, nccl on CUDA, a ``DistributedSampler``; ``--batch-size`` is per
process). Datasets (:data:`DATASETS` names them): the official training sets in their published layouts
with the official augmentation (:func:`igevpp.datasets.build_training_set`, ``--stage`` for the ``mix``
stages), a folder dataset (:class:`igevpp.data.FolderStereo`) and a synthetic one
(:class:`igevpp.data.SyntheticStereo`) for smoke runs; ``--pretrained-backbone`` starts the backbone from
timm's ImageNet weights as the official (:mod:`igevpp.pretrained`). Differences: the
official runs ``num_steps + 1`` steps, this runs ``num_steps``; an empty valid mask makes a loss term 0
instead of NaN; a single iteration (``--train-iters 1``) gets weight 1 (the official formula divides by 0).

Modules: :mod:`~igevpp.training.recipe` (per-model settings, network, optimizer),
:mod:`~igevpp.training.loss`, :mod:`~igevpp.training.data` (datasets, sampler),
:mod:`~igevpp.training.step`, :mod:`~igevpp.training.loop` (:func:`train`),
:mod:`~igevpp.training.checkpoint`, :mod:`~igevpp.training.distributed`, :mod:`~igevpp.training.memory`,
:mod:`~igevpp.training.logs`, :mod:`~igevpp.training.validation`, :mod:`~igevpp.training.cli`.

Run it as ``igev train ...``, ``python -m igevpp.train ...`` or
``torchrun --nproc_per_node N -m igevpp.train ...``.
"""

from .checkpoint import load_state, save_state, save_weights
from .cli import add_train_arguments, check_args, main, run_train
from .data import DATASETS, build_dataset
from .distributed import Distributed
from .loop import train
from .loss import DATASET_GT_LIMITS, LOSS_GAMMA, LossLimits, iteration_weights, loss_limits, sequence_loss
from .recipe import OFFICIAL, PRECISIONS, TrainError, build_model, build_optimizer, training_convolutions
from .step import forward_loss, optimizer_step

__all__ = ["DATASETS", "DATASET_GT_LIMITS", "Distributed", "LOSS_GAMMA", "LossLimits", "OFFICIAL", "PRECISIONS",
           "TrainError", "add_train_arguments", "build_dataset", "build_model", "build_optimizer", "check_args",
           "forward_loss", "iteration_weights", "load_state", "loss_limits", "main", "optimizer_step", "run_train",
           "save_state", "save_weights", "sequence_loss", "train", "training_convolutions"]
