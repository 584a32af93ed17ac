"""Training of the ground-plane YOLOv5 (paper Sec. III "Training results"), YOLOv5-style loop.

Recipe (paper Table I, the rest as in YOLOv5's trainer, re-implemented here)
- SGD, lr0 0.01, momentum 0.937 (Nesterov), weight decay 5e-4, batch 32, 30 epochs, 640 px.
- Three parameter groups: conv/linear weights (with weight decay), BatchNorm weights and biases
  (without). Weight decay is scaled by ``batch * accumulate / nominal_batch`` and gradients are
  accumulated to ``nominal_batch`` = 64 images per optimizer step (YOLOv5's ``nbs``); the last
  partial accumulation of an epoch is stepped too, so an epoch is self-contained (exact resume).
- Warm-up over ``max(warmup_epochs * batches, warmup_min_iters)`` iterations: biases' lr falls
  from ``warmup_bias_lr`` (0.1), the other groups' rises from 0, momentum rises from 0.8, all
  linearly to the epoch's scheduled values. Schedule: ``lr = lr0 * ((1 - e / E)(1 - lrf) + lrf)``.
- Gradient-norm clipping at 10, EMA of the weights (decay ``0.9999 (1 - exp(-updates / 2000))``),
  validation losses with the EMA weights, ``best.pt`` = lowest validation total loss.
- The loss is the model session's :class:`GroundPlaneLoss` (``L = L_obj + L_box``,
  ``L_box = a L_pos + b L_size + g L_yaw``).

Freezing ("freeze the weights and biases from layer 1 up to a certain layer"): the paper numbers
the layers from 1 (backbone 1-10, neck 11-24, head 25), our ``model.model`` list is 0-based, so
paper layer k is ``model.model[k - 1]`` and ``freeze = K`` freezes ``model.model[0:K]`` (the same
as YOLOv5's ``--freeze K``). Table II confirms the mapping: rows 1-11/1-12/1-13 are identical
because paper layers 12 and 13 are ``model.model[11]`` Upsample and ``[12]`` Concat, which have no
parameters (likewise 1-15..17, 1-19..20, 1-22..23). Frozen parameters get ``requires_grad =
False`` and are left out of the optimizer. Their BatchNorm layers stay in training mode by
default, as in YOLOv5 and therefore in the paper: the running mean/variance keep adapting to the
roadside images while the affine weights stay fixed. ``freeze_bn_stats = True`` instead keeps
frozen layers in eval mode (truly fixed functions, the usual fine-tuning practice); it is an
option, not the default, because the paper's Table II was produced the YOLOv5 way.

Distributed: under ``torchrun`` (env ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``) the model is wrapped
in DistributedDataParallel (NCCL on CUDA, gloo on CPU), each rank loads ``batch / world_size``
images of a seeded sharded permutation, and only rank 0 validates and writes files.

Outputs in ``out``: ``results.csv`` (one row per epoch, train_*/val_* losses), ``results.png``,
``last.pt`` (with ``train_state`` for ``resume``) and ``best.pt``; the checkpoint layout is
described in :func:`checkpoint_dict`.
"""

from __future__ import annotations

from roadside_perception.model.train.build import (
    build_loss,
    build_model,
    loss_config,
    resolve_weights,
    weights_search_path,
)
from roadside_perception.model.train.checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    checkpoint_dict,
    load_training_checkpoint,
    resume_config,
    save_checkpoint_file,
)
from roadside_perception.model.train.config import ARCH_SIZES, TrainConfig
from roadside_perception.model.train.loop import TrainResult, evaluate_losses, train
from roadside_perception.model.train.optim import (
    ModelEMA,
    apply_freeze,
    lr_factor,
    make_optimizer,
    param_groups,
    set_lr,
    set_train_mode,
)
from roadside_perception.model.train.results import (
    LOSS_KEYS,
    RESULT_COLUMNS,
    plot_results,
    read_results_csv,
    write_results_csv,
)
from roadside_perception.model.train.runtime import DistInfo, seed_everything, select_device

__all__ = [
    "ARCH_SIZES",
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "LOSS_KEYS",
    "RESULT_COLUMNS",
    "DistInfo",
    "ModelEMA",
    "TrainConfig",
    "TrainResult",
    "apply_freeze",
    "build_loss",
    "build_model",
    "checkpoint_dict",
    "evaluate_losses",
    "load_training_checkpoint",
    "loss_config",
    "lr_factor",
    "make_optimizer",
    "param_groups",
    "plot_results",
    "read_results_csv",
    "resolve_weights",
    "resume_config",
    "save_checkpoint_file",
    "seed_everything",
    "select_device",
    "set_lr",
    "set_train_mode",
    "train",
    "weights_search_path",
    "write_results_csv",
]
