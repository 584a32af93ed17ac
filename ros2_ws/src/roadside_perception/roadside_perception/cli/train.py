"""Train the ground-plane YOLOv5 on a dataset made by make_dataset (paper Sec. III).

Defaults are the paper's (Table I): yolov5s.pt backbone + neck, random head, SGD lr0 0.01,
momentum 0.937 (Nesterov), weight decay 5e-4, batch 32, 30 epochs, 640 px, 3 warm-up epochs,
linear decay to lr0 * 0.01, EMA weights. Writes to --out: results.csv (train/val box, obj, pos,
size, yaw, total per epoch), results.png, last.pt (resumable) and best.pt (lowest val loss).
Progress goes to stderr; a one-line summary to stdout. Multi-GPU: start under torchrun.

examples:
  ros2 run roadside_perception train --data out/dataset --weights yolov5n.pt --freeze 2
  ros2 run roadside_perception train --data out/dataset --weights scratch --arch n \\
      --epochs 5 --batch 8 --imgsz 320 --max-train-images 200 --out runs/quick
  ros2 run roadside_perception train --data out/dataset --resume --out runs/quick
  ros2 run roadside_perception train --data out/dataset --head 2d \
      --weights models/coco_yolov5n.pt --freeze 10 --epochs 3 --out runs/coco_ft
  torchrun --nproc-per-node 2 -m roadside_perception.cli.train --data out/dataset --device cuda

A bare weights name (yolov5n.pt) is searched in $RP_WEIGHTS_DIR, ../shared/weights next to the
repository and ./models. --freeze K freezes paper layers 1..K (= model.model[0:K]; 0: none).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from roadside_perception.errors import RoadsideError
from roadside_perception.model.train import ARCH_SIZES, TrainConfig, resume_config, train


def add_config_options(p: argparse.ArgumentParser) -> None:
    """The TrainConfig flags shared with freeze_study (all but --freeze and --resume). Flags
    not given keep the TrainConfig default (with --resume: the checkpoint's value), so the
    parser must use ``argument_default=argparse.SUPPRESS``."""
    d = TrainConfig(data=Path("."))
    p.add_argument("--data", type=Path, help="dataset directory (with manifest.json)")
    p.add_argument("--weights", help=f"yolov5n.pt | yolov5s.pt | PATH | scratch ({d.weights})")
    p.add_argument("--arch", choices=ARCH_SIZES, help=f"size for --weights scratch ({d.arch})")
    p.add_argument("--epochs", type=int, help=f"({d.epochs})")
    p.add_argument("--batch", type=int, help=f"total batch over all ranks ({d.batch})")
    p.add_argument("--nominal-batch", type=int,
                   help="images per optimizer step: gradients of --batch images are "
                        f"accumulated up to it ({d.nominal_batch}); small fine-tunes on few "
                        "images want more steps, e.g. --nominal-batch 8 with --batch 8")
    p.add_argument("--imgsz", type=int, help=f"square letterbox size, px ({d.imgsz})")
    p.add_argument("--lr0", type=float, help=f"initial learning rate ({d.lr0})")
    p.add_argument("--warmup-epochs", type=float,
                   help=f"warm-up length in epochs, e.g. 0.5 when fine-tuning ({d.warmup_epochs})")
    p.add_argument("--yaw-encoding", choices=("paper", "wrapped"),
                   help="yaw loss: paper MSE on psi_hat, or wrap-aware (paper)")
    p.add_argument("--loss-weights", type=float, nargs=3, metavar=("ALPHA", "BETA", "GAMMA"),
                   help="position, size, yaw loss weights (5 1 10)")
    p.add_argument("--road-user-classes", action="store_true",
                   help="ground-plane head with road-user class logits per anchor (car, truck, "
                        "bus, motorcycle, bicycle, pedestrian; labels' 7th token); default: "
                        "the paper's vehicle-only head")
    p.add_argument("--workers", type=int, help=f"data loader processes ({d.workers})")
    p.add_argument("--device", help="cpu | cuda | cuda:N | auto (auto)")
    p.add_argument("--seed", type=int, help=f"({d.seed})")
    p.add_argument("--out", type=Path, help=f"output directory ({d.out})")
    p.add_argument("--max-train-images", type=int, help="train on a seeded subset")
    p.add_argument("--max-val-images", type=int, help="validate on a seeded subset")
    p.add_argument("--val-every", type=int, help=f"validate every N epochs ({d.val_every})")
    p.add_argument("--patience", type=int,
                   help="stop after N validations without improvement (0: never)")
    p.add_argument("--log-every", type=int, help=f"progress line every N batches ({d.log_every})")
    p.add_argument("--no-augment", action="store_true", help="no photometric augmentation")
    p.add_argument("--no-ema", action="store_true", help="no weights EMA")
    p.add_argument("--head", choices=("ground_plane", "2d"),
                   help="ground_plane: the paper's model (default); 2d: fine-tune a 2-D COCO "
                        "YOLOv5 on labels2d/ for mode two_stage (e.g. --weights "
                        "models/coco_yolov5n.pt)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                argument_default=argparse.SUPPRESS)
    add_config_options(p)
    p.add_argument("--freeze", type=int, help="freeze paper layers 1..K (0: none)")
    p.add_argument("--resume", nargs="?", const=True, metavar="CKPT",
                   help="continue the run in CKPT (default OUT/last.pt); all other options "
                        "except --device, --workers, --epochs come from the checkpoint")
    return p


def config_from_options(data: Path, out: Path, no_augment: bool = False, no_ema: bool = False,
                        **options: object) -> TrainConfig:
    """TrainConfig from parsed flags (names = TrainConfig fields)."""
    extra: dict[str, object] = {"ema": not no_ema}
    if no_augment:
        from roadside_perception.model.data import AugmentConfig

        extra["augment"] = AugmentConfig.off()
    if "loss_weights" in options:
        options["loss_weights"] = tuple(options["loss_weights"])  # type: ignore[call-overload]
    return TrainConfig(data=Path(data), out=Path(out), **options, **extra)  # type: ignore[arg-type]


RESUME_OVERRIDES = ("device", "workers", "epochs")


def run(
    data: Path | None = None, out: Path = TrainConfig.out, resume: Path | bool | None = None,
    no_augment: bool = False, no_ema: bool = False, **options: object,
) -> int:
    """Train (or resume); returns the exit status. ``options``: TrainConfig fields by name."""
    log = logging.getLogger("roadside_perception.cli.train")
    try:
        if resume is not None:
            ckpt = Path(out) / "last.pt" if resume is True else Path(str(resume))
            ignored = sorted(k for k in options if k not in RESUME_OVERRIDES)
            if data is not None:
                ignored.append("data")
            if ignored:
                log.warning("--resume: %s come from the checkpoint; ignoring the flags", ignored)
            cfg = resume_config(ckpt, **{k: options[k] for k in RESUME_OVERRIDES if k in options})
            result = train(cfg, resume=ckpt)
        else:
            if data is None:
                print("train: error: --data is required (or --resume)", file=sys.stderr)
                return 1
            cfg = config_from_options(data, out, no_augment, no_ema, **options)
            result = train(cfg)
    except RoadsideError as err:
        print(f"train: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        log.warning("interrupted; resume with --resume --out %s", out)
        return 130
    last = result.history[-1] if result.history else {}
    summary = {
        "out": str(result.out_dir), "epochs": len(result.history),
        "best_epoch": result.best_epoch, "best_val_total": result.best_fitness,
        "final": {k: last.get(k) for k in ("train_box", "train_obj", "val_box", "val_obj")},
        "stopped_early": result.stopped_early,
    }
    if _is_main():
        (result.out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        print(f"trained {summary['epochs']} epochs, best epoch {result.best_epoch} "
              f"(val total {result.best_fitness:.4f}); results in {result.out_dir}")
    return 0


def _is_main() -> bool:
    import os

    return os.environ.get("RANK", "0") == "0"


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(message)s", datefmt="%H:%M:%S")
    sys.exit(run(**vars(args)))


if __name__ == "__main__":
    main()
