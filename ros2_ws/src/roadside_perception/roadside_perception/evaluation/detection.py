"""Detector-level evaluation on dataset splits (single frames, no tracking).

For every image of the chosen splits of a dataset directory (docs/DESIGN.md "Dataset on disk")
the detector's output is compared with the image's labels:

- Ground truth = the label rows, decoded to frame F metres with the *dataset's* grid and
  ``size_norm_m`` (:func:`rp.ground_truth.labels.decode_labels`). ``make_dataset`` keeps a label
  only for vehicles that are inside the FoV and the grid and not occluded, so the labels are the
  "visible, unoccluded vehicles" of the issue floor. Rows outside the grid (none from
  ``make_dataset``) are left out and counted as ``labels_outside_grid``.
- Matching: per image, Hungarian assignment on the ground distance between centres
  (:func:`rp.evaluation.matching.match_frame`) with gate ``gate_m``; a pair farther than the gate
  is no match. There are no don't-care objects here: a detection of a vehicle that got no label
  (occluded, outside the FoV) counts as a false positive, so precision is a lower bound. Images
  with no label contribute false positives only.
- Recall = TP / n_labels within ``gate_m`` (the floor metric), and also for each gate in
  ``recall_gates_m`` (each an independent matching). Precision = TP / n_detections at ``gate_m``.
- Errors per true positive at ``gate_m`` (so they are truncated at the gate): position = centre
  distance, metres; yaw = |angle_diff(ψ, ψ_gt)| in degrees (wrapped, full heading), with
  ``flipped_fraction`` = share with |Δψ| > 90° (front/back confusion) and the signed
  ``bias_deg``; |Δwidth|, |Δlength| in metres. Statistics ``{n, mean, median, p95, max}``
  (:func:`rp.evaluation.metrics.stats`, None when empty).
- Ungated forms beside them (:func:`rp.evaluation.metrics.ungated`): ``position_error_m_ungated``
  and ``yaw_error_deg_ungated`` count every label, a miss at ``gate_m`` / 180°, so a model that
  finds only the easy vehicles cannot look accurate (with recall below 0.5 the ungated median
  is the gate itself).

Road users: a dataset built with ``make_dataset --road-user-classes`` has a class token per
label (:mod:`rp.ground_truth.labels`). The figures above (overall, per split / scenario / run)
are the *vehicles'*: vehicle-category detections (``object_class`` not bicycle / pedestrian; a
detection without a class is a vehicle) against the vehicle labels, so on a vehicle-only
dataset they are exactly what they were, and a vehicle detection on a pedestrian is a false
positive. ``per_class`` adds, for every VRU class with labels in the evaluated images and for
``vru`` (any VRU class), the detections of that class against its labels, same gates;
``vehicle_detections_on_vrus`` counts the vehicle false positives within ``gate_m`` of a VRU
label (the phantom vehicles of a vehicle-only model).

Results are given overall, per split, per scenario (``s3``) and per run (``s3_r2``).
``max_images`` keeps, per split, that many images evenly spaced in manifest order (all runs
represented, deterministic). The issue's floors (:data:`FLOORS`) are checked by
:func:`check_floors`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TextIO

import cv2
import numpy as np
from numpy.typing import NDArray

from ..errors import DatasetError, EvaluationError
from ..geometry import GridBounds, angle_diff
from ..ground_truth.labels import decode_labels, in_grid, read_label_classes, read_label_file
from ..ground_truth.manifest import DatasetItem, DatasetManifest, load_manifest
from ..road_users import HEAD_CLASSES, category
from .matching import Objects, match_frame
from .metrics import MISSED_YAW_DEG, stats, ungated
from .progress import Progress

__all__ = ["FLOORS", "Floor", "ImageDetector", "ImageResult", "GroupMetrics",
           "DetectionEvalReport", "evaluate_detections", "evaluate_image", "aggregate",
           "check_floors", "format_markdown"]

LOG = logging.getLogger(__name__)


class ImageDetector(Protocol):
    """What is evaluated: :class:`rp.detector.GroundPlaneDetector` or a test fake."""

    def detect(self, images: Sequence[np.ndarray], color: str = "bgr") -> list[list[Any]]:
        """Per image a list of objects with ``x_m, y_m, width_m, length_m, yaw_rad, score``."""
        ...



@dataclass(frozen=True)
class Floor:
    """One acceptance floor: ``metric`` (a :class:`GroupMetrics` path) ``op`` ``value``."""

    metric: str  # "recall" or "<field>.<stat>", e.g. "position_error_m.median"
    op: str  # ">=" or "<="
    value: float
    text: str


FLOORS: tuple[Floor, ...] = (
    Floor("recall", ">=", 0.90, "visible, unoccluded vehicles found within the gate"),
    Floor("position_error_m.median", "<=", 0.5, "median position error, m"),
    Floor("yaw_error_deg.median", "<=", 5.0, "median abs(delta yaw), deg"),
)


@dataclass(frozen=True)
class ImageResult:
    """One evaluated image. ``tp_at_m[k]``: true positives with gate ``gates_m[k]`` of the report
    (``gate_m`` first). Error arrays: float64 (tp,), one entry per true positive at ``gate_m``,
    signed prediction − truth (yaw wrapped to (−π, π])."""

    file: str
    split: str
    scenario: int | None
    run: int | None
    n_labels: int
    n_detections: int
    tp_at_m: tuple[int, ...]
    position_error_m: NDArray[np.float64]
    yaw_error_rad: NDArray[np.float64]
    width_error_m: NDArray[np.float64]
    length_error_m: NDArray[np.float64]
    labels_outside_grid: int = 0

    @property
    def tp(self) -> int:
        return self.tp_at_m[0]

    @property
    def fp(self) -> int:
        return self.n_detections - self.tp

    @property
    def fn(self) -> int:
        return self.n_labels - self.tp


@dataclass(frozen=True)
class GroupMetrics:
    """Aggregate over a set of images (module docstring). ``recall_at_m``: gate (``f"{g:g}"``,
    metres) -> recall; error statistics are dicts ``{n, mean, median, p95, max}``."""

    n_images: int
    n_empty_images: int
    n_labels: int
    n_detections: int
    tp: int
    fp: int
    fn: int
    recall: float | None
    precision: float | None
    recall_at_m: dict[str, float | None]
    fp_on_empty_images: int
    labels_outside_grid: int
    position_error_m: dict[str, Any]
    yaw_error_deg: dict[str, Any]  # of |Δψ|; plus bias_deg, flipped_fraction
    width_error_m: dict[str, Any]  # of |Δwidth|
    length_error_m: dict[str, Any]  # of |Δlength|
    position_error_m_ungated: dict[str, Any]  # misses at gate_m
    yaw_error_deg_ungated: dict[str, Any]  # misses at 180°

    def value(self, path: str) -> float | None:
        """``"recall"`` or ``"position_error_m.median"`` -> the number (None when undefined)."""
        head, _, tail = path.partition(".")
        if not hasattr(self, head):
            raise EvaluationError(f"metric {path!r}: no field {head!r} in GroupMetrics")
        v = getattr(self, head)
        if tail:
            if not isinstance(v, dict) or tail not in v:
                raise EvaluationError(f"metric {path!r}: {head!r} has no entry {tail!r}")
            v = v[tail]
        return None if v is None else float(v)

    def to_dict(self) -> dict[str, Any]:
        return dict(vars(self))


@dataclass(frozen=True)
class DetectionEvalReport:
    """Result of :func:`evaluate_detections`. Breakdown keys: split name, ``s3``, ``s3_r2``."""

    dataset: str
    splits: tuple[str, ...]
    gate_m: float
    gates_m: tuple[float, ...]  # gate_m, then the extra recall gates
    overall: GroupMetrics
    per_split: dict[str, GroupMetrics]
    per_scenario: dict[str, GroupMetrics]
    per_run: dict[str, GroupMetrics]
    images: tuple[ImageResult, ...]
    per_class: dict[str, GroupMetrics] = field(default_factory=dict)  # VRU classes, "vru"
    vehicle_detections_on_vrus: int = 0

    def floors(self) -> dict[str, list[dict[str, Any]]]:
        """:func:`check_floors` of ``overall`` and of each split."""
        out = {"overall": check_floors(self.overall)}
        out.update({k: check_floors(m) for k, m in self.per_split.items()})
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (no NaN); per-image results are left out."""
        group = lambda d: {k: m.to_dict() for k, m in d.items()}  # noqa: E731
        return {"dataset": self.dataset, "splits": list(self.splits), "gate_m": self.gate_m,
                "gates_m": list(self.gates_m), "overall": self.overall.to_dict(),
                "floors": self.floors(), "per_split": group(self.per_split),
                "per_scenario": group(self.per_scenario), "per_run": group(self.per_run),
                "per_class": group(self.per_class),
                "vehicle_detections_on_vrus": self.vehicle_detections_on_vrus}


def check_floors(metrics: GroupMetrics, floors: Sequence[Floor] = FLOORS
                 ) -> list[dict[str, Any]]:
    """``[{metric, op, floor, value, passed, text}]``; an undefined value does not pass."""
    out = []
    for f in floors:
        v = metrics.value(f.metric)
        ok = v is not None and (v >= f.value if f.op == ">=" else v <= f.value)
        out.append({"metric": f.metric, "op": f.op, "floor": f.value, "value": v,
                    "passed": bool(ok), "text": f.text})
    return out


# ------------------------------------------------------------------------------ per image
def _det_array(detections: Sequence[Any]) -> NDArray[np.float64]:
    """(N, 5) ``[x_m, y_m, width_m, length_m, yaw_rad]`` of detection objects."""
    rows = [[d.x_m, d.y_m, d.width_m, d.length_m, d.yaw_rad] for d in detections]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 5)


def _objects(a: NDArray[np.float64]) -> Objects:
    return Objects.build(np.arange(len(a)), a[:, 0:2], a[:, 4], a[:, 2], a[:, 3])


def evaluate_image(detections: Sequence[Any], labels_m: NDArray[np.float64],
                   gates_m: Sequence[float], *, file: str = "", split: str = "",
                   scenario: int | None = None, run: int | None = None,
                   labels_outside_grid: int = 0) -> ImageResult:
    """Match one image's detections to its labels ``(N, 5) [x_m, y_m, width_m, length_m,
    yaw_rad]`` (decoded) for each gate; errors from the matching at ``gates_m[0]``."""
    det = _det_array(detections)
    gt = np.asarray(labels_m, dtype=np.float64).reshape(-1, 5)
    pred_o, gt_o = _objects(det), _objects(gt)
    tps: list[int] = []
    pairs: list[tuple[int, int]] = []
    for k, gate in enumerate(gates_m):
        m = match_frame(pred_o, gt_o, gate_m=float(gate))
        tps.append(len(m.pairs))
        if k == 0:
            pairs = m.pairs
    p = np.array([i for i, _ in pairs], dtype=np.int64)
    g = np.array([j for _, j in pairs], dtype=np.int64)
    d, t = det[p], gt[g]
    return ImageResult(
        file=file, split=split, scenario=scenario, run=run, n_labels=len(gt),
        n_detections=len(det), tp_at_m=tuple(tps),
        position_error_m=np.hypot(d[:, 0] - t[:, 0], d[:, 1] - t[:, 1]),
        yaw_error_rad=np.asarray(angle_diff(d[:, 4], t[:, 4]), dtype=np.float64).reshape(-1),
        width_error_m=d[:, 2] - t[:, 2], length_error_m=d[:, 3] - t[:, 3],
        labels_outside_grid=labels_outside_grid)


# ---------------------------------------------------------------------------- aggregation
def _ratio(num: int, den: int) -> float | None:
    return num / den if den else None


def aggregate(results: Sequence[ImageResult], gates_m: Sequence[float]) -> GroupMetrics:
    """:class:`GroupMetrics` of ``results`` (all matched with the same ``gates_m``)."""
    n_labels = sum(r.n_labels for r in results)
    n_det = sum(r.n_detections for r in results)
    tp = sum(r.tp for r in results)
    cat = lambda name: np.concatenate(  # noqa: E731
        [np.zeros(0)] + [getattr(r, name) for r in results])
    dyaw = np.degrees(cat("yaw_error_rad"))
    pos = cat("position_error_m")
    yaw = stats(np.abs(dyaw))
    yaw["bias_deg"] = float(dyaw.mean()) if dyaw.size else None
    yaw["flipped_fraction"] = float(np.mean(np.abs(dyaw) > 90.0)) if dyaw.size else None
    return GroupMetrics(
        n_images=len(results), n_empty_images=sum(r.n_labels == 0 for r in results),
        n_labels=n_labels, n_detections=n_det, tp=tp, fp=n_det - tp, fn=n_labels - tp,
        recall=_ratio(tp, n_labels), precision=_ratio(tp, n_det),
        recall_at_m={f"{g:g}": _ratio(sum(r.tp_at_m[k] for r in results), n_labels)
                     for k, g in enumerate(gates_m)},
        fp_on_empty_images=sum(r.n_detections for r in results if r.n_labels == 0),
        labels_outside_grid=sum(r.labels_outside_grid for r in results),
        position_error_m=stats(pos), yaw_error_deg=yaw,
        width_error_m=stats(np.abs(cat("width_error_m"))),
        length_error_m=stats(np.abs(cat("length_error_m"))),
        position_error_m_ungated=ungated(pos, n_labels - tp, float(gates_m[0])),
        yaw_error_deg_ungated=ungated(np.abs(dyaw), n_labels - tp, MISSED_YAW_DEG))


def _group(results: Sequence[ImageResult], key: Callable[[ImageResult], tuple[Any, str]],
           gates_m: Sequence[float]) -> dict[str, GroupMetrics]:
    """Results grouped by ``key(r) = (sort key, name)``, in sort-key order."""
    groups: dict[tuple[Any, str], list[ImageResult]] = {}
    for r in results:
        groups.setdefault(key(r), []).append(r)
    return {name: aggregate(rs, gates_m) for (_, name), rs in sorted(groups.items(),
                                                                     key=lambda kv: kv[0])}


def _num(v: int | None) -> int:
    return -1 if v is None else int(v)


def _scenario_key(r: ImageResult) -> tuple[Any, str]:
    return (_num(r.scenario),), f"s{'?' if r.scenario is None else r.scenario}"


def _run_key(r: ImageResult) -> tuple[Any, str]:
    name = f"s{'?' if r.scenario is None else r.scenario}_r{'?' if r.run is None else r.run}"
    return (_num(r.scenario), _num(r.run)), name


# ------------------------------------------------------------------------------- dataset
def _select(manifest: DatasetManifest, split: str, max_images: int | None
            ) -> tuple[DatasetItem, ...]:
    """The split's items in manifest order, or ``max_images`` of them evenly spaced."""
    items = manifest.split([split])
    if not items:
        have = sorted({it.split for it in manifest.items})
        raise DatasetError(f"{manifest.root / 'manifest.json'}: split {split!r} has no images; "
                           f"splits present: {have!r}")
    if max_images is None or max_images >= len(items):
        return items
    idx = np.floor(np.linspace(0, len(items) - 1, max_images) + 0.5).astype(np.int64)
    return tuple(items[i] for i in idx)


def _load_image(root: Path, item: DatasetItem) -> np.ndarray:
    path = root / item.file
    data = np.fromfile(str(path), dtype=np.uint8) if path.is_file() else None
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data is not None and data.size else None
    if img is None:
        raise DatasetError(f"{path}: image missing or not decodable (manifest file "
                           f"{item.file!r})")
    return img


def _load_labels(root: Path, item: DatasetItem, grid: GridBounds, size_norm_m: float
                 ) -> tuple[NDArray[np.float64], int, list[str | None]]:
    """Decoded labels (N, 5) ``[x_m, y_m, width_m, length_m, yaw_rad]`` inside the grid, the
    number of rows outside it, and the class of each row inside (None: no class token)."""
    _, labels = read_label_file(root / item.label)
    if not np.all(np.isfinite(labels)):
        raise DatasetError(f"{root / item.label}: non-finite label values {labels!r}")
    inside = in_grid(labels)
    classes = [None if c < 0 else HEAD_CLASSES[c].value
               for c in read_label_classes(root / item.label)[inside].tolist()]
    return decode_labels(labels[inside], grid, size_norm_m), int((~inside).sum()), classes


VRU_GROUPS: dict[str, tuple[str, ...]] = {"bicycle": ("bicycle",),
                                          "pedestrian": ("pedestrian",),
                                          "vru": ("bicycle", "pedestrian")}


def _is_vru(object_class: object) -> bool:
    return object_class is not None and category(str(object_class)) == "vru"


def _on_vrus(dets: Sequence[Any], vru_labels_m: NDArray[np.float64], gate_m: float) -> int:
    """Vehicle false positives within ``gate_m`` of a VRU label (matched at ``gate_m`` to the
    vehicle labels first: only the unmatched ones count)."""
    if not len(dets) or not len(vru_labels_m):
        return 0
    xy = _det_array(dets)[:, 0:2]
    d = np.linalg.norm(xy[:, None, :] - vru_labels_m[None, :, 0:2], axis=2)
    return int(np.count_nonzero(d.min(axis=1) <= gate_m))


def _check_args(splits: Sequence[str], gates_m: Sequence[float], batch_size: int,
                max_images: int | None) -> None:
    if isinstance(splits, str) or not splits:
        raise EvaluationError(f"splits {splits!r}: expected a non-empty sequence of split names")
    if not all(np.isfinite(g) and g > 0 for g in gates_m):
        raise EvaluationError(f"gates {tuple(gates_m)!r}: expected finite values > 0 m")
    if batch_size < 1:
        raise EvaluationError(f"batch_size {batch_size!r}: expected >= 1")
    if max_images is not None and max_images < 1:
        raise EvaluationError(f"max_images {max_images!r}: expected >= 1 or None")


def _check_manifest(manifest: DatasetManifest, detector: ImageDetector) -> GridBounds:
    if manifest.yaw_encoding != "paper":
        raise DatasetError(f"{manifest.root / 'manifest.json'}: yaw_encoding "
                           f"{manifest.yaw_encoding!r}, expected 'paper'")
    grid = GridBounds(**manifest.grid)
    det_grid = getattr(detector, "grid", None)
    if det_grid is not None and det_grid != grid:
        LOG.warning("detector grid %s differs from the dataset grid %s: detections outside the "
                    "detector grid cannot match", det_grid, grid)
    return grid


def evaluate_detections(
    detector: ImageDetector,
    dataset_dir: str | Path,
    splits: Sequence[str] = ("test_in",),
    gate_m: float = 1.0,
    batch_size: int = 8,
    max_images: int | None = None,
    progress: TextIO | None = None,
    *,
    recall_gates_m: Sequence[float] = (2.0,),
) -> DetectionEvalReport:
    """Detect on every image of ``splits`` (``max_images`` per split) in batches, match to the
    labels and aggregate (module docstring). ``progress``: stream for the progress line."""
    gates = (float(gate_m), *(float(g) for g in recall_gates_m if float(g) != float(gate_m)))
    _check_args(splits, gates, batch_size, max_images)
    manifest = load_manifest(dataset_dir)
    grid = _check_manifest(manifest, detector)
    work = [(s, it) for s in dict.fromkeys(splits) for it in _select(manifest, s, max_images)]
    prog = Progress(progress, len(work), "evaluate_model", unit="images")
    results: list[ImageResult] = []
    class_results: dict[str, list[ImageResult]] = {name: [] for name in VRU_GROUPS}
    seen_classes: set[str | None] = set()
    on_vrus = 0
    for start in range(0, len(work), batch_size):
        chunk = work[start:start + batch_size]
        images = [_load_image(manifest.root, it) for _, it in chunk]
        dets = detector.detect(images)
        if len(dets) != len(images):
            raise EvaluationError(f"detector returned {len(dets)} results for {len(images)} "
                                  "images; expected one list per image")
        for (split, it), d in zip(chunk, dets, strict=True):
            labels_m, outside, classes = _load_labels(manifest.root, it, grid,
                                                      manifest.size_norm_m)
            vru = np.array([_is_vru(c) for c in classes], dtype=bool)
            vehicle_dets = [x for x in d if not _is_vru(getattr(x, "object_class", None))]
            meta = {"file": it.file, "split": split, "scenario": it.scenario, "run": it.run}
            results.append(evaluate_image(vehicle_dets, labels_m[~vru], gates,
                                          labels_outside_grid=outside, **meta))
            seen_classes.update(c for c, v in zip(classes, vru, strict=True) if v)
            for name, cls in VRU_GROUPS.items():
                keep = np.array([c in cls for c in classes], dtype=bool)
                class_results[name].append(evaluate_image(
                    [x for x in d if getattr(x, "object_class", None) in cls],
                    labels_m[keep], gates, **meta))
            matched = match_frame(_objects(_det_array(vehicle_dets)),
                                  _objects(labels_m[~vru]), gate_m=gates[0])
            on_vrus += _on_vrus([vehicle_dets[i] for i in matched.false_pos], labels_m[vru],
                                gates[0])
        prog.update(len(chunk))
    prog.done()
    order = {s: i for i, s in enumerate(dict.fromkeys(splits))}
    return DetectionEvalReport(
        dataset=str(dataset_dir), splits=tuple(order), gate_m=float(gate_m), gates_m=gates,
        overall=aggregate(results, gates),
        per_split=_group(results, lambda r: (order[r.split], r.split), gates),
        per_scenario=_group(results, _scenario_key, gates),
        per_run=_group(results, _run_key, gates), images=tuple(results),
        per_class={name: aggregate(rs, gates) for name, rs in class_results.items()
                   if seen_classes & set(VRU_GROUPS[name])},
        vehicle_detections_on_vrus=on_vrus)


# ------------------------------------------------------------------------------- markdown
def _f(v: float | None, spec: str) -> str:
    return "–" if v is None else format(v, spec)


def _row(name: str, m: GroupMetrics, gates_m: Sequence[float]) -> str:
    rec = " | ".join(_f(m.recall_at_m[f"{g:g}"], ".3f") for g in gates_m)
    p, y = m.position_error_m, m.yaw_error_deg
    pu, yu = m.position_error_m_ungated, m.yaw_error_deg_ungated
    return (f"| {name} | {m.n_images} | {m.n_labels} | {rec} | {_f(m.precision, '.3f')} | "
            f"{_f(p['median'], '.3f')} | {_f(p['p95'], '.3f')} | {_f(pu['median'], '.3f')} | "
            f"{_f(pu['p95'], '.3f')} | {_f(y['median'], '.2f')} | {_f(y['p95'], '.2f')} | "
            f"{_f(yu['median'], '.2f')} | {_f(yu['p95'], '.2f')} | "
            f"{_f(y['flipped_fraction'], '.3f')} | "
            f"{_f(m.width_error_m['median'], '.3f')} | {_f(m.length_error_m['median'], '.3f')} |")


def format_markdown(report: DetectionEvalReport, title: str = "Detector evaluation") -> str:
    """A short Markdown report: floors, then one table row per split and per run."""
    gates = report.gates_m
    head = ("| group | images | labels | " + " | ".join(f"recall@{g:g}m" for g in gates)
            + " | precision | pos med m | pos p95 m | pos med m, misses at gate | pos p95 m, "
            "misses at gate | dyaw med deg | dyaw p95 deg | dyaw med deg, misses at 180 | dyaw "
            "p95 deg, misses at 180 | flips | dw med m | dl med m |")
    sep = "|" + "---|" * (15 + len(gates))
    lines = [f"# {title}", "", f"Dataset `{report.dataset}`, splits {', '.join(report.splits)}; "
             f"Hungarian matching on centre distance, gate {report.gate_m:g} m (errors of the "
             f"matches within it; the *misses at gate* columns count every label, a miss at "
             f"{report.gate_m:g} m / 180°).", "", "## Floors", "",
             "| group | metric | floor | value | pass |", "|---|---|---|---|---|"]
    for group, checks in report.floors().items():
        lines += [f"| {group} | {c['text']} | {c['op']} {c['floor']:g} | "
                  f"{_f(c['value'], '.3f')} | {'yes' if c['passed'] else 'NO'} |" for c in checks]
    lines += ["", "## Metrics", "", head, sep, _row("**overall**", report.overall, gates)]
    lines += [_row(k, m, gates) for k, m in report.per_split.items()]
    lines += [_row(k, m, gates) for k, m in report.per_run.items()]
    if report.per_class:
        lines += ["", "## Pedestrians and cyclists", "",
                  "The rows above are the vehicles. Here each VRU class's detections against its "
                  f"labels (*vru*: any VRU class). Vehicle false positives within "
                  f"{report.gate_m:g} m of a VRU label: {report.vehicle_detections_on_vrus}.",
                  "", head, sep]
        lines += [_row(k, m, gates) for k, m in report.per_class.items()]
    return "\n".join(lines) + "\n"
