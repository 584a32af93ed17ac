"""End to end (issue 12): the drone's video instead of exact tracks, through the whole chain.

Two arms, everything else the same (images, split, seed, training settings, test truth):

  exact       the synthetic runs' exact UAV tracks (uav_tracks.csv written by `synth`)
  extracted   for each train/val run, its hover video rendered *without* the track CSV
              (`uav_extract synth`, the run's own UAV clock, a view centred over the camera's
              field of view), then `uav_extract extract` -> uav_tracks.csv

  -> make_dataset -> train (short, from the COCO YOLOv5n) -> evaluate_model on test_in (runs 5
  of scenarios 1, 2, 4, labels from the exact tracks for both arms) and bag_tool eval on
  s1_r5, s2_r5, s4_r5 (exact truth). The issue's floor: the extracted arm within 10 % of the
  exact arm in recall within 1 m and median position error.

Every step skips what is done (training resumes from last.pt), so the script can be rerun
after an interruption; each command is printed before it runs. Run from the repository root
after `source env.sh`:

    nice -n 10 python benchmarks/uav_e2e/run_e2e.py               # all steps
    nice -n 10 python benchmarks/uav_e2e/run_e2e.py --steps uav   # one step
    python benchmarks/uav_e2e/run_e2e.py --steps summary          # tables from what exists
"""

from __future__ import annotations

import argparse
import csv
import filecmp
import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
ALL_TRAINVAL = [f"s{s}_r{r}" for s in (1, 2, 4) for r in (1, 2, 3, 4)]
TRAINVAL = list(ALL_TRAINVAL)                 # --trainval-runs narrows it
TEST = ["s1_r5", "s2_r5", "s4_r5"]
ARMS = ("exact", "extracted")
STEPS = ("data", "uav", "datasets", "train", "eval", "summary")
# the training settings the summary reads back from each model's checkpoint
TRAIN_KEYS = ("data", "weights", "seed", "epochs", "batch", "nominal_batch", "imgsz", "lr0",
              "warmup_epochs", "freeze", "yaw_encoding", "max_train_images", "max_val_images")
# command-line options of the training (reported from the checkpoints, not from this command)
TRAIN_OPTS = ("weights", "continue_from", "seeds", "freeze", "imgsz", "epochs", "batch",
              "nominal_batch", "lr0", "warmup_epochs", "yaw_encoding", "max_train", "max_val")


def sh(cmd: list[str], log: Path | None = None) -> None:
    print("+ " + " ".join(shlex.quote(c) for c in cmd), flush=True)
    if log is None:
        subprocess.run(cmd, check=True)
        return
    with log.open("a") as f:
        subprocess.run(cmd, check=True, stdout=f, stderr=subprocess.STDOUT)


def rp(*args: str) -> list[str]:
    return ["ros2", "run", "roadside_perception", *args]


def step_data(a: argparse.Namespace) -> None:
    if all((a.runs / r / "run.json").exists() for r in TRAINVAL + TEST):
        return
    sh(rp("synth", "--out", str(a.runs), "--seed", str(a.seed), "--scenarios", "1", "2", "4"))


def step_uav(a: argparse.Namespace) -> None:
    """Hover video of each train/val run on the run's UAV clock, then uav_extract."""
    for name in TRAINVAL:
        run = a.runs / name
        meta = json.loads((run / "run.json").read_text())
        d = a.work / "uav" / name
        video, ext = d / "video", d / "ext"
        if not (video / "uav_video.json").exists():
            # video frame 0 = UAV time 0 = roadside stamp uav_t0_stamp_ns (make_dataset's clock)
            lead = (meta["first_stamp_ns"] - meta["uav_t0_stamp_ns"]) * 1e-9
            w, h = a.uav_size.split("x")
            sh(rp("uav_extract", "synth", "--out", str(video), "--scenario",
                  str(meta["scenario"]), "--run", str(meta["run"]), "--seed", str(meta["seed"]),
                  "--start-s", f"{meta['start_s'] - lead:.6f}", "--duration-s",
                  f"{meta['duration_s'] + lead + 0.5:.6f}", "--fps", str(a.uav_fps),
                  "--width", w, "--height", h, "--m-per-px", str(a.uav_m_per_px),
                  "--centre-m", *map(str, a.uav_centre)))
        if a.traffic_side:
            # the standard site drives on the right: a vehicle that never moved gets its front
            # from that (--traffic-side; only tracks left unresolved without it change). One
            # extraction with the flag; a stabilisation already made in ext/ is reused
            side = d / f"ext_{a.traffic_side}"
            side.mkdir(parents=True, exist_ok=True)
            if (ext / "stabilisation.csv").exists() and not (side / "stabilisation.csv").exists():
                shutil.copy(ext / "stabilisation.csv", side / "stabilisation.csv")
            ext, flag = side, ["--traffic-side", a.traffic_side]
        else:
            flag = []
        if not (ext / "summary.json").exists():
            sh(rp("uav_extract", "extract", str(video / "video.avi"), "--top-view",
                  str(video / "top_view.yaml"), "--clean-plate", str(video / "clean_plate.png"),
                  "--out", str(ext), *flag))
        score = ext / "score.json"
        if not score.exists():
            out = subprocess.run(rp("uav_extract", "score", str(ext / "uav_tracks.csv"),
                                    str(video / "truth.csv")), check=True,
                                 capture_output=True, text=True).stdout
            score.write_text(out)
        fake = a.work / f"runs_extracted{'_' + a.traffic_side if a.traffic_side else ''}" / name
        fake.mkdir(parents=True, exist_ok=True)
        for f in ("run.json", "calibration.yaml", "bag"):
            if not (fake / f).exists():
                (fake / f).symlink_to((run / f).resolve())
        if not (fake / "uav_tracks.csv").exists() or not filecmp.cmp(
                ext / "uav_tracks.csv", fake / "uav_tracks.csv", shallow=False):
            shutil.copy(ext / "uav_tracks.csv", fake / "uav_tracks.csv")  # else make_dataset
            # would see a new mtime and rebuild the run


def step_datasets(a: argparse.Namespace) -> None:
    if "exact" in a.arms:
        sh(rp("make_dataset", "--runs", *[str(a.runs / r) for r in TRAINVAL + TEST], "--out",
              str(a.sub / "ds_exact"), "--seed", str(a.seed)))
    if "extracted" in a.arms:
        tag = f"_{a.traffic_side}" if a.traffic_side else ""
        sh(rp("make_dataset", "--runs",
              *[str(a.work / f"runs_extracted{tag}" / r) for r in TRAINVAL],
              "--out", str(a.sub / "ds_extracted"), "--seed", str(a.seed)))


def _model_dirs(a: argparse.Namespace, arm: str, seed: int) -> tuple[Path, Path]:
    """(training dir, evaluation dir) of one arm and training seed under this design's tag."""
    base = a.sub / a.tag if a.tag else a.sub
    sfx = f"_s{seed}" if a.tag else ""
    return base / f"train_{arm}{sfx}", base / f"eval_{arm}{sfx}"


def step_train(a: argparse.Namespace) -> None:
    for seed in a.seeds:
        for arm in a.arms:
            out, _ = _model_dirs(a, arm, seed)
            if (out / "summary.json").exists():
                continue
            if (out / "last.pt").exists():
                sh(rp("train", "--resume", "--out", str(out)))
                continue
            opt = [] if a.lr0 is None else ["--lr0", str(a.lr0)]
            opt += [] if not a.max_train else ["--max-train-images", str(a.max_train)]
            opt += [] if not a.max_val else ["--max-val-images", str(a.max_val)]
            weights = a.weights
            if a.continue_from:
                # each arm goes on from its own model of the same seed in that design
                weights = str(_model_dirs(argparse.Namespace(sub=a.sub, tag=a.continue_from),
                                          arm, seed)[0] / "best.pt")
            sh(rp("train", "--data", str(a.sub / f"ds_{arm}"), "--weights", weights,
                  "--freeze", str(a.freeze), "--imgsz", str(a.imgsz), "--epochs",
                  str(a.epochs), "--batch", str(a.batch), "--nominal-batch",
                  str(a.nominal_batch or a.batch), "--warmup-epochs", str(a.warmup_epochs),
                  "--yaw-encoding", a.yaw_encoding, "--seed", str(seed), *opt,
                  "--workers", "1", "--out", str(out)))


def step_eval(a: argparse.Namespace) -> None:
    for seed in a.seeds:
        for arm in a.arms:
            tr, ev = _model_dirs(a, arm, seed)
            model = tr / "best.pt"
            if not (ev / "detection_metrics.json").exists():
                sh(rp("evaluate_model", "--data", str(a.sub / "ds_exact"), "--model",
                      str(model), "--splits", "test_in", "--gate-m", "1.0", "--out", str(ev)))
            for run in TEST:
                if not (ev / "bag" / run / "metrics.json").exists():
                    sh(rp("bag_tool", "eval", str(a.runs / run), "--model", str(model),
                          "--no-figures", "--out", str(ev / "bag" / run)))


def _label_agreement(a: argparse.Namespace) -> dict:
    """Labels of the train/val images from extracted vs exact tracks (Hungarian, 2 m)."""
    from bench_uav_extract import _labels
    from roadside_perception.geometry import angle_diff
    from scipy.optimize import linear_sum_assignment
    la, lb = _labels(a.sub / "ds_exact"), _labels(a.sub / "ds_extracted")
    pos, yaw, dw, dl, n_a, n_b = [], [], [], [], 0, 0
    for k, b in lb.items():
        x = la.get(k, np.zeros((0, 5)))
        n_a, n_b = n_a + len(x), n_b + len(b)
        if not len(x) or not len(b):
            continue
        dd = np.linalg.norm(x[:, None, :2] - b[None, :, :2], axis=2)
        r, c = linear_sum_assignment(np.where(dd < 2.0, dd, 1e6))
        for i, j in zip(r, c, strict=True):
            if dd[i, j] < 2.0:
                pos.append(dd[i, j])
                yaw.append(abs(float(angle_diff(b[j, 4], x[i, 4]))))
                dw.append(b[j, 2] - x[i, 2])
                dl.append(b[j, 3] - x[i, 3])
    return {"exact_labels": n_a, "extracted_labels": n_b, "matched_2m": len(pos),
            "pos_median_m": float(np.median(pos)), "pos_p95_m": float(np.percentile(pos, 95)),
            "yaw_median_deg": float(np.degrees(np.median(yaw))),
            "yaw_flipped_fraction": float(np.mean(np.asarray(yaw) > np.pi / 2)),
            "width_mean_err_m": float(np.mean(dw)), "length_mean_err_m": float(np.mean(dl))}


def _model_row(a: argparse.Namespace, arm: str, seed: int) -> dict | None:
    """test_in (exact labels) and bag_tool figures of one trained model; None if not evaluated."""
    tr, ev = _model_dirs(a, arm, seed)
    if not (ev / "detection_metrics.json").exists():
        return None
    m = json.loads((ev / "detection_metrics.json").read_text())
    t = m["per_split"]["test_in"]
    row = {"images": t["n_images"], "labels": t["n_labels"],
           "recall_1m": t["recall_at_m"]["1"], "recall_2m": t["recall_at_m"]["2"],
           "precision": t["precision"], "pos_median_m": t["position_error_m"]["median"],
           "yaw_median_deg": t["yaw_error_deg"]["median"],
           "per_run": {k: {"recall_1m": v["recall_at_m"]["1"],
                           "pos_median_m": v["position_error_m"]["median"]}
                       for k, v in m["per_run"].items()}}
    summ = json.loads((tr / "summary.json").read_text()) \
        if (tr / "summary.json").exists() else {}
    row["train"] = {k: summ[k] for k in ("epochs", "best_epoch", "best_val_total",
                                         "best_val_loss", "stopped_early") if k in summ}
    if (tr / "results.csv").exists():
        with (tr / "results.csv").open() as f:
            rows = list(csv.DictReader(f))
        row["train"]["val_total"] = [float(r["val_total"]) for r in rows if r.get("val_total")]
        row["train"]["images_per_s"] = [float(r["images_per_s"]) for r in rows
                                        if r.get("images_per_s")]
    if (tr / "best.pt").exists():
        from roadside_perception.model.weights import load_checkpoint

        cfg = load_checkpoint(tr / "best.pt").train_config or {}
        row["train"]["config"] = {k: cfg.get(k) for k in TRAIN_KEYS}
    row["tracker"] = {}
    for run in TEST:
        p = ev / "bag" / run / "metrics.json"
        if p.exists():
            b = json.loads(p.read_text())
            row["tracker"][run] = {"precision": b["precision"], "recall": b["recall"],
                                   "pos_median_m": b["position_error_m"]["median"],
                                   "yaw_median_deg": b["yaw_error_deg"]["median"]}
    return row


def _model_lines(models: dict[str, dict[int, dict]]) -> list[str]:
    if not models:
        return []
    lines = ["## Models on the in-context test (test_in: s1_r5, s2_r5, s4_r5; exact labels)",
             "", "| arm | seed | recall 1 m | recall 2 m | precision | pos median m | yaw "
             "median deg | best epoch / epochs | val loss per epoch |",
             "|---|---|---|---|---|---|---|---|---|"]
    for arm in ARMS:
        for seed, r in models.get(arm, {}).items():
            tr = r["train"]
            curve = " ".join(f"{v:.3f}" for v in tr.get("val_total", []))
            lines.append(f"| {arm} | {seed} | {r['recall_1m']:.3f} | {r['recall_2m']:.3f} | "
                         f"{r['precision']:.3f} | {r['pos_median_m']:.3f} | "
                         f"{r['yaw_median_deg']:.2f} | {tr.get('best_epoch', '?')} / "
                         f"{tr.get('epochs', '?')} | {curve} |")
    lines += ["", "Per test run (detector, exact labels): recall 1 m / pos median m", "",
              "| arm | seed | " + " | ".join(TEST) + " |", "|---|---|" + "---|" * len(TEST)]
    for arm in ARMS:
        for seed, r in models.get(arm, {}).items():
            cells = [f"{r['per_run'][t]['recall_1m']:.3f} / {r['per_run'][t]['pos_median_m']:.3f}"
                     if t in r["per_run"] else "-" for t in TEST]
            lines.append(f"| {arm} | {seed} | " + " | ".join(cells) + " |")
    lines += ["", "Tracked (bag_tool eval, exact truth):", "",
              "| run | arm | seed | precision | recall | pos median m | yaw median deg |",
              "|---|---|---|---|---|---|---|"]
    for run in TEST:
        for arm in ARMS:
            for seed, r in models.get(arm, {}).items():
                t = r["tracker"].get(run)
                if t:
                    lines.append(f"| {run} | {arm} | {seed} | {t['precision']:.3f} | "
                                 f"{t['recall']:.3f} | {t['pos_median_m']:.3f} | "
                                 f"{t['yaw_median_deg']:.2f} |")
    missing = [f"{arm} (seeds {sorted(set(models.get('exact', {})) - set(models.get(arm, {})))})"
               for arm in ARMS if set(models.get(arm, {})) != set(models.get("exact", {}))]
    if missing or len(models) < len(ARMS):
        lines += ["", f"Not evaluated yet: {missing or sorted(set(ARMS) - set(models))}."]
    return lines


def _floor(models: dict[str, dict[int, dict]], pairs: list[int]) -> dict:
    """The issue's floor on the seed-mean of each arm, and the ratios of each seed's pair (the
    spread between seeds says how much of a difference is training noise)."""
    mean = {arm: {k: float(np.mean([models[arm][sd][k] for sd in pairs]))
                  for k in ("recall_1m", "pos_median_m")} for arm in ARMS}
    e, x = mean["exact"], mean["extracted"]
    per_seed = {str(sd): {"recall_ratio": models["extracted"][sd]["recall_1m"]
                          / models["exact"][sd]["recall_1m"],
                          "pos_median_ratio": models["extracted"][sd]["pos_median_m"]
                          / models["exact"][sd]["pos_median_m"]} for sd in pairs}
    spread = {arm: {k: float(np.ptp([models[arm][sd][k] for sd in pairs]))
                    for k in ("recall_1m", "pos_median_m")} for arm in ARMS}
    return {"seeds": pairs, "mean": mean, "per_seed": per_seed, "seed_range": spread,
            "recall_ratio": x["recall_1m"] / e["recall_1m"],
            "pos_median_ratio": x["pos_median_m"] / e["pos_median_m"],
            "recall_within_10pct": bool(x["recall_1m"] >= 0.9 * e["recall_1m"]),
            "pos_within_10pct": bool(x["pos_median_m"] <= 1.1 * e["pos_median_m"])}


def _floor_lines(f: dict, pairs: list[int]) -> list[str]:
    ok = {True: "met", False: "NOT met"}
    lines = ["", f"Floor (extracted within 10 % of exact; means over training seeds {pairs}): "
             f"recall 1 m {f['mean']['extracted']['recall_1m']:.3f} vs "
             f"{f['mean']['exact']['recall_1m']:.3f}, ratio {f['recall_ratio']:.3f} "
             f"({ok[f['recall_within_10pct']]}); median position error "
             f"{f['mean']['extracted']['pos_median_m']:.3f} vs "
             f"{f['mean']['exact']['pos_median_m']:.3f} m, ratio {f['pos_median_ratio']:.3f} "
             f"({ok[f['pos_within_10pct']]})."]
    if len(pairs) > 1:
        lines += ["", "Per training seed (extracted / exact): " + "; ".join(
            f"seed {sd}: recall {v['recall_ratio']:.3f}, position {v['pos_median_ratio']:.3f}"
            for sd, v in f["per_seed"].items()) + ". Range between seeds: " + "; ".join(
            f"{arm} recall {v['recall_1m']:.3f}, position {v['pos_median_m']:.3f} m"
            for arm, v in f["seed_range"].items()) + "."]
    return lines


def _figure(models: dict[str, dict[int, dict]], path: Path) -> None:
    """Validation loss per epoch of every model (each arm on its own labels) and the test_in
    recall within 1 m and median position error (exact labels) per arm and seed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    colour = {"exact": "tab:blue", "extracted": "tab:orange"}
    for arm, rows in models.items():
        for k, (seed, r) in enumerate(sorted(rows.items())):
            v = r["train"].get("val_total", [])
            ax[0].plot(range(1, len(v) + 1), v, "o-", color=colour[arm],
                       ls=("-", "--", ":")[k % 3], label=f"{arm} seed {seed}")
            for j, key in enumerate(("recall_1m", "pos_median_m")):
                x = list(ARMS).index(arm) + 0.15 * (k - (len(rows) - 1) / 2)
                ax[1 + j].bar(x, r[key], width=0.14, color=colour[arm])
                ax[1 + j].text(x, r[key], f"{r[key]:.3f}", ha="center", va="bottom",
                               fontsize=7)
    ax[0].set(xlabel="epoch", ylabel="validation loss (own labels)", yscale="log")
    ax[0].legend(fontsize=7)
    for j, t in enumerate(("test_in recall within 1 m", "test_in median position error m")):
        ax[1 + j].set(title=t, xticks=range(len(ARMS)), xticklabels=ARMS)
    ax[1].set_ylim(0, 1.05)
    for a_ in ax:
        a_.grid(True, alpha=0.3)
    fig.suptitle("End to end: fine-tuned on exact vs extracted drone labels (bars: one per "
                 "training seed)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def step_summary(a: argparse.Namespace) -> None:
    res: dict = {"settings": {k: (str(v) if isinstance(v, Path) else v)
                              for k, v in vars(a).items()
                              if k not in ("steps", "sub", "arms", *TRAIN_OPTS)},
           "trainval_runs": TRAINVAL}
    ext = f"ext_{a.traffic_side}" if a.traffic_side else "ext"
    res["extraction"] = {r: json.loads((a.work / "uav" / r / ext / "score.json").read_text())
                         for r in TRAINVAL if (a.work / "uav" / r / ext / "score.json").exists()}
    if (a.sub / "ds_extracted" / "manifest.json").exists():
        res["labels"] = _label_agreement(a)
        me = json.loads((a.sub / "ds_exact" / "manifest.json").read_text())
        mx = json.loads((a.sub / "ds_extracted" / "manifest.json").read_text())
        res["labels"]["splits_exact"], res["labels"]["splits_extracted"] = \
            me["splits"], mx["splits"]
    lines = ["# End to end: drone video -> uav_extract -> make_dataset -> train -> eval",
             "", "Settings: " + ", ".join(f"{'dataset split seed' if k == 'seed' else k} {v}"
                                         for k, v in res["settings"].items()), ""]
    if res["extraction"]:
        lines += ["## Extraction (train/val runs, against the video's exact truth)", "",
                  "| run | found | centre RMS m | yaw RMS deg | size max m | speed RMSE m/s "
                  "| id sw |", "|---|---|---|---|---|---|---|"]
        for r, s in res["extraction"].items():
            lines.append(f"| {r} | {s['found_fraction']:.3f} | {s['centre_rms_m']:.3f} | "
                         f"{s['yaw_rms_deg']:.2f} | {s['size_max_abs_err_m']:.2f} | "
                         f"{s['speed_rmse_mps']:.3f} | {s['id_switches']} |")
        lines.append("")
    if "labels" in res:
        lb = res["labels"]
        lines += ["## Labels (train/val images)", "",
                  f"exact {lb['exact_labels']}, extracted {lb['extracted_labels']}, matched "
                  f"within 2 m {lb['matched_2m']}; position difference median "
                  f"{lb['pos_median_m']:.3f} m (p95 {lb['pos_p95_m']:.3f}), yaw median "
                  f"{lb['yaw_median_deg']:.2f} deg ({100 * lb['yaw_flipped_fraction']:.1f} % "
                  f"flipped > 90 deg), width {lb['width_mean_err_m']:+.3f} m, "
                  f"length {lb['length_mean_err_m']:+.3f} m (mean, extracted - exact); "
                  f"splits exact {lb['splits_exact']}, extracted {lb['splits_extracted']}", ""]
    models: dict[str, dict[int, dict]] = {}       # arm -> seed -> figures
    for arm in ARMS:
        for seed in a.seeds:
            row = _model_row(a, arm, seed)
            if row is not None:
                models.setdefault(arm, {})[seed] = row
    res["models"] = {arm: {str(k): v for k, v in rows.items()} for arm, rows in models.items()}
    cfgs = [r["train"].get("config", {}) for rows in models.values() for r in rows.values()]
    if cfgs:
        same = {k: v for k, v in cfgs[0].items() if all(c.get(k) == v for c in cfgs)}
        res["training"] = {"common": same, "per_model": {
            f"{arm}_s{sd}": {k: v for k, v in r["train"].get("config", {}).items()
                             if k not in same}
            for arm, rows in models.items() for sd, r in rows.items()}}
        lines += ["Training (read from the models' checkpoints; the same for every model): "
                  + ", ".join(f"{k} {v}" for k, v in same.items()) + "; per model: "
                  + "; ".join(f"{m}: " + ", ".join(f"{k} {v}" for k, v in d.items())
                              for m, d in res["training"]["per_model"].items()), ""]
    lines += _model_lines(models)
    pairs = [sd for sd in a.seeds if all(sd in models.get(arm, {}) for arm in ARMS)]
    if pairs:
        res["floor"] = _floor(models, pairs)
        lines += _floor_lines(res["floor"], pairs)
    name = f"results_{a.tag}" if a.tag else "results"   # no tag: the first, short design
    if models and a.tag:
        _figure(models, HERE / f"{name}.png")
        lines += ["", f"![validation loss per epoch and test_in figures per model]({name}.png)"]
    text = "\n".join(lines) + "\n"
    print(text)
    (HERE / f"{name}.md").write_text(text)
    (HERE / f"{name}.json").write_text(json.dumps(res, indent=1) + "\n")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", nargs="+", choices=STEPS, default=list(STEPS))
    p.add_argument("--arms", nargs="+", choices=ARMS, default=list(ARMS),
                   help="datasets / train / eval only these arms (the exact arm needs no "
                        "video: it can train while the videos are extracted)")
    p.add_argument("--trainval-runs", default=",".join(ALL_TRAINVAL),
                   help="the train/val runs of both arms (default: runs 1-4 of scenarios 1, 2, "
                        "4)")
    p.add_argument("--runs", type=Path, default=Path("data/runs"),
                   help="standard synthetic runs (synth --out DIR --seed 0)")
    p.add_argument("--work", type=Path, default=Path("data/uav_e2e"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--uav-size", default="600x600",
                   help="hover video size (600x600 at 0.1 m/px: 60 x 60 m, the labels' area)")
    p.add_argument("--uav-m-per-px", type=float, default=0.1,
                   help="ground resolution (0.1: a drone twice the paper's altitude, which "
                        "fits this benchmark in a shared 2-core CPU; 0.05 with 1200x1200)")
    p.add_argument("--uav-fps", type=float, default=10.0)
    p.add_argument("--uav-centre", type=float, nargs=2, default=(12.5, 12.5),
                   help="F point under the drone: the middle of the labels' x, y range "
                        "(-15..40 m on the standard site)")
    p.add_argument("--traffic-side", choices=("right", "left", "none"), default="right",
                   help="uav_extract --traffic-side for vehicles that never moved (the "
                        "synthetic site drives on the right; none: left unresolved)")
    p.add_argument("--weights", default="../shared/weights/yolov5n.pt",
                   help="the start of both arms' training: the COCO YOLOv5n (the first, short "
                        "comparison) or a ground-plane model that never saw this site's labels "
                        "(fine-tuning, e.g. issue 11's held-out-site twin model)")
    p.add_argument("--tag", default="",
                   help="name of this training design: its models and evaluations go to "
                        "WORK/<runs choice>/<tag>/{train,eval}_<arm>_s<seed> (no tag: "
                        "train_<arm>, eval_<arm>, one seed)")
    p.add_argument("--continue-from", default="", metavar="TAG",
                   help="instead of --weights, each arm and seed starts from its own best.pt "
                        "in design TAG (a second fine-tuning stage: does the comparison hold "
                        "as the training goes on?)")
    p.add_argument("--seeds", type=int, nargs="+",
                   help="training seeds (default: --seed); each seed trains both arms, so the "
                        "spread between seeds shows the training noise")
    p.add_argument("--freeze", type=int, default=2)
    p.add_argument("--imgsz", type=int, default=320)
    p.add_argument("--epochs", type=int, default=2)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--nominal-batch", type=int, default=0, help="(0: --batch)")
    p.add_argument("--lr0", type=float, default=None, help="(train's default)")
    p.add_argument("--warmup-epochs", type=float, default=0.5)
    p.add_argument("--yaw-encoding", choices=("paper", "wrapped"), default="paper")
    p.add_argument("--max-train", type=int, default=800, help="(0: every training image)")
    p.add_argument("--max-val", type=int, default=150, help="(0: every validation image)")
    a = p.parse_args()
    a.traffic_side = None if a.traffic_side == "none" else a.traffic_side
    a.seeds = a.seeds or [a.seed]
    if not a.tag and len(a.seeds) > 1:
        p.error("--seeds with more than one seed needs --tag")
    TRAINVAL[:] = [r for r in a.trainval_runs.split(",") if r]
    if not TRAINVAL or set(TRAINVAL) - set(ALL_TRAINVAL):
        p.error(f"--trainval-runs {a.trainval_runs!r}: expected some of {ALL_TRAINVAL}")
    # videos and extractions per run in WORK/uav, WORK/runs_extracted; datasets, models and
    # evaluations of this choice of train/val runs in WORK/<choice>
    a.sub = a.work / (("all" if TRAINVAL == ALL_TRAINVAL else "_".join(TRAINVAL))
                      + (f"_{a.traffic_side}" if a.traffic_side else ""))
    a.sub.mkdir(parents=True, exist_ok=True)
    for s in STEPS:
        if s in a.steps:
            globals()[f"step_{s}"](a)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
