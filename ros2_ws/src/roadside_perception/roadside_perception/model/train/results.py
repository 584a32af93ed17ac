"""results.csv (one row per epoch, ``train_*``/``val_*`` losses; empty cells for epochs without
validation) and results.png."""

from __future__ import annotations

import csv
from pathlib import Path

LOSS_KEYS = ("box", "obj", "pos", "size", "yaw", "total")


RESULT_COLUMNS = ("epoch", "lr", *(f"train_{k}" for k in LOSS_KEYS),
                  *(f"val_{k}" for k in LOSS_KEYS), "images_per_s")


def write_results_csv(history: list[dict[str, float | None]], path: Path) -> None:
    """One row per epoch; empty cells where an epoch was not validated."""
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(RESULT_COLUMNS)
        for r in history:
            w.writerow(["" if r.get(c) is None else (int(r[c]) if c == "epoch" else  # type: ignore[arg-type]
                        f"{r[c]:.6g}") for c in RESULT_COLUMNS])


def read_results_csv(path: Path) -> list[dict[str, float | None]]:
    with path.open(newline="", encoding="utf-8") as f:
        return [{k: (float(v) if v != "" else None) for k, v in r.items()}
                for r in csv.DictReader(f)]


def plot_results(history: list[dict[str, float | None]], path: Path) -> None:
    """results.png: one panel per loss component, train and val against epoch (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5))
    ep = [r["epoch"] for r in history]
    for ax, k in zip(axes.flat, LOSS_KEYS, strict=True):
        for split, style in (("train", "-o"), ("val", "--s")):
            pts = [(e, r[f"{split}_{k}"]) for e, r in zip(ep, history, strict=True)
                   if r[f"{split}_{k}"] is not None]
            if pts:
                ax.plot(*zip(*pts, strict=True), style, ms=3, label=split)
        ax.set_title(f"{k} loss")
        ax.set_xlabel("epoch")
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
