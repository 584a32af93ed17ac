"""Build the training dataset directory from recorded runs (DESIGN.md "Dataset on disk").

Layout written to ``DATASET/``::

    manifest.json        format "roadside-gp-dataset", version 1, calibration, grid,
                         size_norm_m, yaw_encoding "paper", images[], splits{}, drops{}, runs[],
                         config{}
    images/sS_rR_FFFFFF.jpg   roadside frame F of scenario S run R: JPEG bytes as recorded
    labels/sS_rR_FFFFFF.txt   one line per kept vehicle (format: :mod:`.labels`); may be empty
    labels2d/sS_rR_FFFFFF.txt the same vehicles' 2-D image boxes, YOLO format (:mod:`.boxes2d`)
    runs/sS_rR.json           per-run completion record (entries, drops, input fingerprint)
    figures/                  with ``figures=True`` (:mod:`.figures`)

``F`` is the image's index on the image topic (0-based, before the stride); frames kept are
0, stride, 2·stride, ... Every frame kept by the stride is written, with an empty label file when
no vehicle is visible. ``drops`` counts every (frame, vehicle) pair that got no label, by reason
(:data:`~.visibility.REASONS`), over the whole dataset; ``runs[i].drops`` per run.

Splits (:class:`SplitProtocol`, paper protocol by default): scenarios 1, 2, 4 with runs 1–4 are
split at random 80/20 into ``train`` / ``val`` per run, with ``numpy.random.default_rng([seed,
scenario, run])`` (so a run's split does not depend on which other runs are built); runs 5 of
those scenarios are ``test_in``; scenario 3 (any run) is ``test_out``. Every run of a scenario in
``trainval_all_scenarios`` (site-twin runs, scenario 10+) is split into ``train`` / ``val`` the
same way, whatever its run number. A run the protocol does not cover is an error.

Rerunning into an existing directory is safe: a run whose ``runs/<name>.json`` exists with the
same fingerprint (configuration, offset and the size/mtime of its input files) is skipped;
otherwise its old ``images/``/``labels/`` files are deleted and it is rebuilt. The manifest is
rewritten atomically from the runs requested in this call (other runs' files are left alone
and not listed; a warning names them).

The manifest's ``calibration`` is the first run's (sorted by scenario, run); a run whose
calibration differs has its own ``calibration`` in its ``runs[]`` entry.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import write_text
from ..errors import ConfigError, DatasetError
from .boxes2d import format_labels2d, hull_box
from .labels import format_labels
from .manifest import FORMAT, SPLITS, VERSION, manifest_document
from .runs import (
    IMAGE_TOPIC,
    FrameLabels,
    LabelConfig,
    RunInputs,
    RunLabeller,
    image_topic_info,
    iter_image_frames,
)
from .visibility import REASONS

__all__ = ["FORMAT", "VERSION", "SPLITS", "SplitProtocol", "DatasetConfig", "Progress",
           "RunSummary", "DatasetReport", "build_dataset", "build_run"]

log = logging.getLogger(__name__)



@dataclass(frozen=True)
class SplitProtocol:
    """Which runs go to which split (defaults: the paper's protocol)."""

    trainval_scenarios: tuple[int, ...] = (1, 2, 4)
    trainval_runs: tuple[int, ...] = (1, 2, 3, 4)
    test_in_runs: tuple[int, ...] = (5,)
    test_out_scenarios: tuple[int, ...] = (3,)
    val_fraction: float = 0.2
    trainval_all_scenarios: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not 0.0 <= self.val_fraction < 1.0:
            raise ConfigError(f"val_fraction {self.val_fraction!r}: expected 0 <= f < 1")
        for name in ("trainval_scenarios", "trainval_all_scenarios"):
            both = set(getattr(self, name)) & set(self.test_out_scenarios)
            if both:
                raise ConfigError(f"scenarios {sorted(both)!r} are both train/val ({name}) and "
                                  "test_out")
        both = set(self.trainval_scenarios) & set(self.trainval_all_scenarios)
        if both:
            raise ConfigError(f"scenarios {sorted(both)!r} are in both trainval_scenarios and "
                              "trainval_all_scenarios")
        both = set(self.trainval_runs) & set(self.test_in_runs)
        if both:
            raise ConfigError(f"runs {sorted(both)!r} are both train/val and test_in")

    def group(self, scenario: int, run: int) -> str | None:
        """'trainval', 'test_in', 'test_out' or None (not covered)."""
        if scenario in self.test_out_scenarios:
            return "test_out"
        if scenario in self.trainval_all_scenarios:
            return "trainval"
        if scenario in self.trainval_scenarios:
            if run in self.trainval_runs:
                return "trainval"
            if run in self.test_in_runs:
                return "test_in"
        return None

    def check(self, scenario: int, run: int) -> str:
        """:meth:`group`, or DatasetError when the protocol does not cover the run."""
        g = self.group(scenario, run)
        if g is None:
            raise DatasetError(
                f"run s{scenario}_r{run} (scenario {scenario}, run {run}) is not covered by the "
                f"split protocol {asdict(self)!r}; expected a train/val, test_in or test_out run")
        return g

    def assign(self, scenario: int, run: int, n_frames: int, seed: int) -> list[str]:
        """Split name of each of a run's ``n_frames`` frames (in frame order)."""
        g = self.check(scenario, run)
        if g != "trainval":
            return [g] * n_frames
        perm = np.random.default_rng([seed, scenario, run]).permutation(n_frames)
        out = ["train"] * n_frames
        for i in perm[: int(round(self.val_fraction * n_frames))]:
            out[int(i)] = "val"
        return out


@dataclass(frozen=True)
class DatasetConfig:
    labels: LabelConfig = field(default_factory=LabelConfig)
    split: SplitProtocol = field(default_factory=SplitProtocol)
    stride: int = 1
    seed: int = 0
    image_topic: str = IMAGE_TOPIC
    offset_ns: int | None = None  # overrides every run's run.json uav_t0_stamp_ns
    figures: bool = False

    def __post_init__(self) -> None:
        if self.stride < 1:
            raise ConfigError(f"stride {self.stride!r}: expected an integer >= 1")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("figures")
        if not d["labels"]["road_user_classes"]:           # as before the option existed
            d["labels"].pop("road_user_classes")
        if d["labels"]["track_format"]["columns"]["object_class"] == "class":
            d["labels"]["track_format"]["columns"].pop("object_class")
        if not d["split"]["trainval_all_scenarios"]:      # as before the option existed
            d["split"].pop("trainval_all_scenarios")
        return json.loads(json.dumps(d, default=str))


@dataclass(frozen=True)
class Progress:
    run: str
    frames_done: int  # over all runs of this call
    frames_total: int | None
    labels_done: int
    elapsed_s: float


@dataclass(frozen=True)
class RunSummary:
    name: str
    scenario: int
    run: int
    skipped: bool  # already complete, reused
    frames: int
    labels: int
    drops: dict[str, int]
    record: dict[str, Any]


@dataclass(frozen=True)
class DatasetReport:
    out_dir: Path
    runs: tuple[RunSummary, ...]
    splits: dict[str, int]
    drops: dict[str, int]
    n_images: int
    n_labels: int
    elapsed_s: float


def _stat(p: Path) -> list[Any]:
    files = sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else [p]
    return [[str(q.relative_to(p.parent)), q.stat().st_size, q.stat().st_mtime_ns]
            for q in files if q.exists()]


def _fingerprint(inputs: RunInputs, cfg: DatasetConfig) -> str:
    key = {"config": cfg.to_dict(), "uav_t0_stamp_ns": inputs.uav_t0_stamp_ns,
           "files": [_stat(p) for p in (inputs.bag, inputs.tracks_csv, inputs.calibration,
                                        inputs.directory / "run.json")]}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()


def _clear_run(out: Path, name: str) -> None:
    for sub, ext in (("images", "jpg"), ("labels", "txt"), ("labels2d", "txt")):
        for p in (out / sub).glob(f"{name}_*.{ext}"):
            p.unlink()
    (out / "runs" / f"{name}.json").unlink(missing_ok=True)


def _frame_record(fl: FrameLabels, name: str, inputs: RunInputs) -> dict[str, Any]:
    stem = f"{name}_{fl.frame:06d}"
    return {"file": f"images/{stem}.jpg", "label": f"labels/{stem}.txt",
            "label2d": f"labels2d/{stem}.txt",
            "scenario": inputs.scenario, "run": inputs.run, "frame": fl.frame,
            "stamp_ns": fl.stamp_ns, "n_labels": int(np.count_nonzero(fl.visibility.keep))}


def _labels2d(fl: FrameLabels, cal: Any) -> str:
    """2-D boxes of the kept vehicles (their outlines from the occlusion filter)."""
    w, h = cal.camera.width, cal.camera.height
    keep = np.flatnonzero(fl.visibility.keep)
    boxes = [hull_box(fl.visibility.outlines_px[i], w, h) for i in keep]
    arr = np.array([b if b is not None else [np.nan] * 4 for b in boxes]).reshape(-1, 4)
    return format_labels2d(arr, fl.states.length_m[keep], w, h, fl.kept_classes or None)


def build_run(inputs: RunInputs, out: Path, cfg: DatasetConfig,
              on_frame: Callable[[FrameLabels], None] | None = None,
              labeller: RunLabeller | None = None) -> RunSummary:
    """Label and write one run into ``out`` (which has images/, labels/, runs/)."""
    name = inputs.name
    labeller = labeller or RunLabeller(inputs, cfg.labels)
    info = image_topic_info(inputs.bag, cfg.image_topic)
    if info.first_stamp_ns is not None and info.last_stamp_ns is not None:
        labeller.check_overlap(info.first_stamp_ns, info.last_stamp_ns)
    _clear_run(out, name)
    entries: list[dict[str, Any]] = []
    drops: Counter[str] = Counter()
    for img in iter_image_frames(inputs.bag, cfg.image_topic, cfg.stride):
        fl = labeller.label(img.frame, img.stamp_ns)
        rec = _frame_record(fl, name, inputs)
        (out / rec["file"]).write_bytes(img.data)
        classes = fl.kept_classes if cfg.labels.road_user_classes else None
        (out / rec["label"]).write_text(format_labels(fl.kept_ids, fl.kept_labels, classes),
                                        encoding="utf-8")
        (out / rec["label2d"]).write_text(_labels2d(fl, labeller.cal), encoding="utf-8")
        entries.append(rec)
        drops.update(fl.drop_counts())
        if on_frame is not None:
            on_frame(fl)
    if not entries:
        raise DatasetError(f"{inputs.bag}: no image on topic {cfg.image_topic!r}")
    for rec, split in zip(entries, cfg.split.assign(inputs.scenario, inputs.run, len(entries),
                                                     cfg.seed), strict=True):
        rec["split"] = split
    record = {
        "name": name, "scenario": inputs.scenario, "run": inputs.run,
        "fingerprint": _fingerprint(inputs, cfg), "uav_t0_stamp_ns": inputs.uav_t0_stamp_ns,
        "offset_source": inputs.offset_source, "source": str(inputs.directory),
        "calibration": labeller.cal.to_dict(), "frames": len(entries),
        "labels": sum(e["n_labels"] for e in entries),
        "drops": {r: int(drops.get(r, 0)) for r in REASONS},
        "smoothing": {"dropped_segments": [list(x) for x in labeller.smoothing_report.dropped],
                      "shrunk_windows": [list(x) for x in labeller.smoothing_report.shrunk]},
        "entries": entries}
    write_text(out / "runs" / f"{name}.json", json.dumps(record))
    return _summary(record, skipped=False)


def _summary(record: dict[str, Any], skipped: bool) -> RunSummary:
    return RunSummary(name=record["name"], scenario=record["scenario"], run=record["run"],
                      skipped=skipped, frames=record["frames"], labels=record["labels"],
                      drops=dict(record["drops"]), record=record)


def _complete_record(out: Path, inputs: RunInputs, cfg: DatasetConfig) -> dict[str, Any] | None:
    p = out / "runs" / f"{inputs.name}.json"
    try:
        rec = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    if rec.get("fingerprint") != _fingerprint(inputs, cfg):
        return None
    files_ok = all((out / e["file"]).is_file() and (out / e["label"]).is_file()
                   and "label2d" in e and (out / e["label2d"]).is_file()
                   for e in rec.get("entries", []))
    return rec if files_ok else None


def _manifest(out: Path, runs: Sequence[RunSummary], cfg: DatasetConfig) -> dict[str, Any]:
    base_cal = runs[0].record["calibration"]
    images = [e for r in runs for e in r.record["entries"]]
    splits = Counter(e["split"] for e in images)
    drops: Counter[str] = Counter()
    for r in runs:
        drops.update(r.drops)
    run_list = []
    for r in runs:
        item = {k: v for k, v in r.record.items() if k not in ("entries", "calibration")}
        if r.record["calibration"] != base_cal:
            item["calibration"] = r.record["calibration"]
        run_list.append(item)
    return manifest_document(
        calibration=base_cal, size_norm_m=cfg.labels.size_norm_m, images=images,
        splits={s: int(splits.get(s, 0)) for s in SPLITS},
        drops={k: int(drops.get(k, 0)) for k in REASONS},
        n_labels=sum(r.labels for r in runs), runs=run_list, config=cfg.to_dict())


def build_dataset(run_dirs: Sequence[str | Path], out_dir: str | Path,
                  cfg: DatasetConfig | None = None,
                  progress: Callable[[Progress], None] | None = None) -> DatasetReport:
    """Build (or update) ``out_dir`` from ``run_dirs``; see the module docstring."""
    cfg = cfg or DatasetConfig()
    if not run_dirs:
        raise DatasetError("no run directories given; expected at least one")
    inputs = sorted((RunInputs.load(d, cfg.offset_ns) for d in run_dirs),
                    key=lambda r: (r.scenario, r.run))
    names = Counter(r.name for r in inputs)
    dup = [n for n, c in names.items() if c > 1]
    if dup:
        raise DatasetError(f"runs {dup!r} given more than once (scenario/run must be unique)")
    for r in inputs:
        cfg.split.check(r.scenario, r.run)
    out = Path(out_dir)
    for sub in ("images", "labels", "labels2d", "runs"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    _warn_stale(out, {r.name for r in inputs})
    todo = {r.name: _complete_record(out, r, cfg) is None for r in inputs}
    total = sum(-(-image_topic_info(r.bag, cfg.image_topic).count // cfg.stride)
                for r in inputs if todo[r.name])
    t0 = time.monotonic()
    done = [0, 0]

    def on_frame(name: str) -> Callable[[FrameLabels], None]:
        def cb(fl: FrameLabels) -> None:
            done[0] += 1
            done[1] += int(np.count_nonzero(fl.visibility.keep))
            if progress is not None:
                progress(Progress(name, done[0], total, done[1], time.monotonic() - t0))
        return cb

    summaries: list[RunSummary] = []
    for r in inputs:
        rec = None if todo[r.name] else _complete_record(out, r, cfg)
        if rec is not None:
            log.info("%s: complete with the same inputs and configuration; skipped", r.name)
            summaries.append(_summary(rec, skipped=True))
        else:
            summaries.append(build_run(r, out, cfg, on_frame(r.name)))
        if cfg.figures and (rec is None or not (out / "figures" / r.name).is_dir()):
            from .figures import write_run_figures
            write_run_figures(r, out / "figures" / r.name, cfg)
    manifest = _manifest(out, summaries, cfg)
    write_text(out / "manifest.json", json.dumps(manifest, indent=1))
    return DatasetReport(out_dir=out, runs=tuple(summaries), splits=manifest["splits"],
                         drops=manifest["drops"], n_images=len(manifest["images"]),
                         n_labels=manifest["n_labels"], elapsed_s=time.monotonic() - t0)


def _warn_stale(out: Path, names: set[str]) -> None:
    stale = sorted(p.stem for p in (out / "runs").glob("*.json") if p.stem not in names)
    if stale:
        log.warning("%s holds runs %s not requested now: their files stay, the manifest will "
                    "not list them", out, stale)
