"""Layer-freezing study (paper Sec. III, Table II and Figs. 9-10): one training run per K.

For each --freeze K (paper layers 1..K frozen; 0 = "No Freeze") the same training recipe runs
in OUT/freeze_KK/ (sequentially, through the train API). A finished run found there is reused,
an unfinished one is resumed, so an interrupted study continues where it stopped. Writes:
  table2.csv / table2.md   end (last-epoch) train/val box and objectness losses per K (Table II)
  curves.csv               epoch-wise train/val box and objectness losses of every K
  fig9_box_loss.png        box loss, train (solid) and val (dashed) vs epoch per K (Fig. 9)
  fig10_obj_loss.png       objectness loss, likewise (Fig. 10)

examples:
  ros2 run roadside_perception freeze_study --data out/dataset --weights yolov5s.pt \\
      --freeze 0 1 2 3 5 10 15 --epochs 30 --out runs/freeze
  ros2 run roadside_perception freeze_study --data out/dataset --weights yolov5n.pt \\
      --freeze 0 2 10 --epochs 3 --imgsz 320 --max-train-images 300 --out runs/freeze_quick
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from roadside_perception.cli.train import add_config_options, config_from_options
from roadside_perception.errors import ConfigError, RoadsideError
from roadside_perception.model.train import (
    TrainConfig,
    load_training_checkpoint,
    read_results_csv,
    resume_config,
    train,
)

logger = logging.getLogger(__name__)

Row = dict[str, float | None]
TABLE_COLUMNS = ("train_box", "val_box", "train_obj", "val_obj")


def freeze_label(k: int) -> str:
    """Row label of Table II: ``No Freeze`` or ``1-K``."""
    return "No Freeze" if k == 0 else f"1-{k}"


def run_one(base: TrainConfig, k: int, out: Path) -> list[Row]:
    """Train (or reuse / resume) freeze depth ``k`` in ``out/freeze_KK``; its results rows."""
    cfg = dataclasses.replace(base, freeze=k, out=out / f"freeze_{k:02d}")
    last = cfg.out / "last.pt"
    if last.is_file():
        ckpt = load_training_checkpoint(last)
        if _comparable(ckpt["train_config"]) != _comparable(cfg.to_dict()):
            raise ConfigError(f"{last}: was trained with another configuration; remove "
                              f"{cfg.out} or choose another --out")
        if int(ckpt["epoch"]) >= cfg.epochs:
            logger.info("freeze %s: reusing the finished run in %s", freeze_label(k), cfg.out)
            return read_results_csv(cfg.out / "results.csv")
        logger.info("freeze %s: resuming %s at epoch %d", freeze_label(k), cfg.out, ckpt["epoch"])
        result = train(resume_config(last, device=cfg.device, workers=cfg.workers), resume=last)
    else:
        logger.info("freeze %s: training in %s", freeze_label(k), cfg.out)
        result = train(cfg)
    return list(result.history)


def _comparable(d: dict[str, object]) -> dict[str, object]:
    """A train_config without the fields that do not change the results."""
    return {k: v for k, v in d.items() if k not in ("device", "workers", "log_every")}


def write_table(results: dict[int, list[Row]], out: Path) -> None:
    """Table II: end values of train/val box and objectness losses per freeze depth."""
    with (out / "table2.csv").open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["freeze", "label", "epochs", *TABLE_COLUMNS])
        for k, rows in results.items():
            end = rows[-1]
            w.writerow([k, freeze_label(k), int(end["epoch"] or 0),
                        *(_num(end.get(c)) for c in TABLE_COLUMNS)])
    lines = ["| Freeze | L_box train | L_box val | L_obj train | L_obj val |",
             "|---|---|---|---|---|"]
    for k, rows in results.items():
        lines.append(f"| {freeze_label(k)} | "
                     + " | ".join(_num(rows[-1].get(c)) for c in TABLE_COLUMNS) + " |")
    epochs = sorted({int(rows[-1]["epoch"] or 0) for rows in results.values()})
    caption = (f"End loss values (at epoch {', '.join(map(str, epochs))}) of the box and "
               "objectness losses for the training and validation datasets.")
    (out / "table2.md").write_text("\n".join(lines) + f"\n\n{caption}\n", encoding="utf-8")


def _num(v: float | None) -> str:
    return "" if v is None else f"{v:.4f}"


def write_curves(results: dict[int, list[Row]], out: Path) -> None:
    """curves.csv plus Figs. 9 (box) and 10 (objectness): train solid, val dashed, per K."""
    with (out / "curves.csv").open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["freeze", "epoch", *TABLE_COLUMNS])
        for k, rows in results.items():
            for r in rows:
                w.writerow([k, int(r["epoch"] or 0), *(_num(r.get(c)) for c in TABLE_COLUMNS)])
    for key, name, title in (("box", "fig9_box_loss.png", "Box loss"),
                             ("obj", "fig10_obj_loss.png", "Objectness loss")):
        _plot(results, key, title, out / name)


def _plot(results: dict[int, list[Row]], key: str, title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, (k, rows) in enumerate(results.items()):
        c = colors[j % len(colors)]
        for split, style in (("train", "-"), ("val", "--")):
            pts = [(r["epoch"], r[f"{split}_{key}"]) for r in rows
                   if r.get(f"{split}_{key}") is not None]
            if pts:
                ax.plot(*zip(*pts, strict=True), style, color=c,
                        label=f"{freeze_label(k)} {split}")
    ax.set_xlabel("epoch")
    ax.set_ylabel(f"L_{key}")
    ax.set_yscale("log")
    ax.set_title(f"{title}: train (solid) and validation (dashed) per freezing configuration")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_study(base: TrainConfig, freezes: Sequence[int], out: Path) -> dict[int, list[Row]]:
    """Train every K in ``freezes`` and write the table, curves and figures to ``out``."""
    if not freezes or len(set(freezes)) != len(freezes) or min(freezes) < 0:
        raise ConfigError(f"--freeze {list(freezes)!r}: expected distinct depths >= 0")
    out.mkdir(parents=True, exist_ok=True)
    results: dict[int, list[Row]] = {}
    for k in freezes:
        results[k] = run_one(base, k, out)
        write_table(results, out)  # partial tables after each K
    write_curves(results, out)
    return results


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="freeze_study", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                argument_default=argparse.SUPPRESS)
    add_config_options(p)
    p.add_argument("--freeze", type=int, nargs="+", required=True, metavar="K",
                   help="freeze depths to train (paper layers 1..K; 0 = no freeze)")
    return p


def run(freeze: Sequence[int], data: Path | None = None, out: Path = Path("runs/freeze"),
        **options: object) -> int:
    if data is None:
        print("freeze_study: error: --data is required", file=sys.stderr)
        return 1
    try:
        base = config_from_options(data, out, **options)  # type: ignore[arg-type]
        results = run_study(base, list(freeze), Path(out))
    except RoadsideError as err:
        print(f"freeze_study: error: {err}", file=sys.stderr)
        return 1
    print(f"freeze study: {len(results)} runs; Table II in {Path(out) / 'table2.md'}")
    print((Path(out) / "table2.md").read_text(encoding="utf-8"), end="")
    return 0


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(message)s", datefmt="%H:%M:%S")
    sys.exit(run(**vars(args)))


if __name__ == "__main__":
    main()
