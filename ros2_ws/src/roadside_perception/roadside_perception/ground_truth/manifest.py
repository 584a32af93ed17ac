"""The dataset manifest ``DATASET/manifest.json`` (docs/DESIGN.md "Dataset on disk"), one home.

:func:`rp.ground_truth.dataset.build_dataset` writes it (format :data:`FORMAT`, version
:data:`VERSION`, splits :data:`SPLITS`); training (:mod:`rp.model.data`) and detector evaluation
(:mod:`rp.evaluation.detection`) read it with :func:`load_manifest`. Plain Python (no torch), so
evaluation and tools can read a dataset without the training stack.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import DatasetError

__all__ = ["FORMAT", "VERSION", "SPLITS", "DatasetItem", "DatasetManifest", "load_manifest",
           "manifest_document"]

FORMAT = "roadside-gp-dataset"
VERSION = 1
SPLITS = ("train", "val", "test_in", "test_out")


@dataclass(frozen=True)
class DatasetItem:
    """One manifest entry: paths relative to the dataset root, split name and provenance."""

    file: str
    label: str
    split: str
    scenario: int | None = None
    run: int | None = None
    frame: int | None = None
    stamp_ns: int | None = None
    label2d: str | None = None  # labels2d/<image>.txt (YOLO format), when the dataset has them


@dataclass(frozen=True)
class DatasetManifest:
    """The parsed ``manifest.json`` of a dataset directory.

    ``grid`` is the manifest's grid dict (``x_min_m``, ``x_max_m``, ``y_min_m``, ``y_max_m``);
    ``calibration`` the site calibration dict (``Calibration.to_dict()``), kept verbatim.
    """

    root: Path
    grid: dict[str, float]
    size_norm_m: float
    yaw_encoding: str
    items: tuple[DatasetItem, ...]
    calibration: dict[str, Any] = field(default_factory=dict)

    def split(self, names: Sequence[str]) -> tuple[DatasetItem, ...]:
        """Items whose split is one of ``names``, in manifest order."""
        return tuple(it for it in self.items if it.split in names)


def manifest_document(*, calibration: dict[str, Any], size_norm_m: float,
                      images: list[dict[str, Any]], splits: dict[str, int],
                      drops: dict[str, int], n_labels: int, runs: list[dict[str, Any]],
                      config: dict[str, Any]) -> dict[str, Any]:
    """The manifest.json object :func:`load_manifest` reads (``grid`` = the calibration's;
    yaw in the paper encoding). ``images``: per image ``file, label, split, scenario, run,
    frame, stamp_ns`` (+ counts); ``runs``: per-run completion records."""
    return {"format": FORMAT, "version": VERSION, "calibration": calibration,
            "grid": calibration["grid"], "size_norm_m": float(size_norm_m),
            "yaw_encoding": "paper", "images": images, "splits": splits, "drops": drops,
            "n_labels": int(n_labels), "runs": runs, "config": config}


def _require(obj: dict[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if key not in obj:
        raise DatasetError(f"{where}: missing key {key!r}")
    value = obj[key]
    if not isinstance(value, kind) or isinstance(value, bool):
        raise DatasetError(f"{where}: key {key!r} = {value!r}, expected {kind}")
    return value


def load_manifest(root: Path | str) -> DatasetManifest:
    """Read and validate ``root/manifest.json``; :class:`DatasetError` names file and key."""
    root = Path(root)
    path = root / "manifest.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise DatasetError(f"{path}: no manifest.json (is {str(root)!r} a dataset dir?)") from err
    except (OSError, json.JSONDecodeError) as err:
        raise DatasetError(f"{path}: cannot read manifest: {err}") from err
    if not isinstance(doc, dict):
        raise DatasetError(f"{path}: top level is {type(doc).__name__}, expected an object")
    if doc.get("format") != FORMAT or doc.get("version") != VERSION:
        raise DatasetError(
            f"{path}: format/version {doc.get('format')!r}/{doc.get('version')!r}, "
            f"expected {FORMAT!r}/{VERSION}"
        )
    grid = _require(doc, "grid", dict, str(path))
    for key in ("x_min_m", "x_max_m", "y_min_m", "y_max_m"):
        _require(grid, key, (int, float), f"{path}: grid")
    size_norm_m = float(_require(doc, "size_norm_m", (int, float), str(path)))
    items = []
    for i, entry in enumerate(_require(doc, "images", list, str(path))):
        where = f"{path}: images[{i}]"
        if not isinstance(entry, dict):
            raise DatasetError(f"{where} = {entry!r}, expected an object")
        items.append(
            DatasetItem(
                file=_require(entry, "file", str, where),
                label=_require(entry, "label", str, where),
                split=_require(entry, "split", str, where),
                scenario=entry.get("scenario"),
                run=entry.get("run"),
                frame=entry.get("frame"),
                stamp_ns=entry.get("stamp_ns"),
                label2d=entry.get("label2d"),
            )
        )
    return DatasetManifest(
        root=root,
        grid={k: float(grid[k]) for k in ("x_min_m", "x_max_m", "y_min_m", "y_max_m")},
        size_norm_m=size_norm_m,
        yaw_encoding=str(doc.get("yaw_encoding", "paper")),
        items=tuple(items),
        calibration=dict(doc.get("calibration") or {}),
    )
