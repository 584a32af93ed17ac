"""Tables and a figure for the site-twin experiment (issue 11) from the evaluation outputs of
``run_experiment.sh eval``: detector metrics (``evaluate_model``: runs/eval_<R>/
detection_metrics.json) and tracker metrics (``bag_tool eval``: runs/eval_<R>/bag_eval/<run>/
metrics.json) for each recipe R. Writes benchmarks/twin/results.md, results.json and
fig_recall.png.

    python benchmarks/twin/summarize.py --recipes A B B3 B4 B5 [--runs-dir runs]
    python benchmarks/twin/summarize.py --site heldout --recipes HO_A HO_B HO_C

``--site heldout`` writes results_heldout.{md,json} and fig_recall_heldout.png (the skewed-4way
site: scenarios 20, 21 runs 5 in context, scenario 22 the third test scenario).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent
GROUPS = ("test_in", "test_out")
SITES = {  # figure columns, title, file suffix and recall floor per site
    "standard": (["test_in", "test_out", "s1_r5", "s2_r5", "s4_r5", "s3_r1", "s3_r2", "s3_r3",
                  "s3_r4", "s3_r5"],
                 "Site twin: in context (runs 5) and out of context (scenario 3)", "", 0.85),
    "heldout": (["test_in", "test_out", "s20_r5", "s21_r5", "s22_r1", "s22_r2", "s22_r3",
                 "s22_r4", "s22_r5"],
                "Held-out site (skewed-4way): runs 5 of the flown scenarios 20, 21 (test_in) "
                "and scenario 22 (test_out)", "_heldout", 0.80),
}


def _detector_row(m: dict) -> dict:
    return {"images": m["n_images"], "labels": m["n_labels"],
            "recall_1m": m["recall_at_m"]["1"], "recall_2m": m["recall_at_m"]["2"],
            "precision": m["precision"], "pos_median_m": m["position_error_m"]["median"],
            "pos_p95_m": m["position_error_m"]["p95"],
            "yaw_median_deg": m["yaw_error_deg"]["median"],
            "yaw_p95_deg": m["yaw_error_deg"]["p95"],
            "flips": m["yaw_error_deg"]["flipped_fraction"]}


def _tracker_row(m: dict) -> dict:
    return {"precision": m["precision"], "recall": m["recall"],
            "pos_median_m": m["position_error_m"]["median"],
            "yaw_median_deg": m["yaw_error_deg"]["median"],
            "speed_median_mps": m["speed_error_mps"]["median"], "id_switches": m["id_switches"]}


def collect(runs_dir: Path, recipes: list[str]) -> dict:
    out: dict = {}
    for r in recipes:
        d = json.loads((runs_dir / f"eval_{r}" / "detection_metrics.json").read_text())
        det = {g: _detector_row(d["per_split"][g]) for g in GROUPS}
        det.update({k: _detector_row(v) for k, v in d["per_run"].items()})
        trk = {p.parent.name: _tracker_row(json.loads(p.read_text()))
               for p in sorted((runs_dir / f"eval_{r}" / "bag_eval").glob("*/metrics.json"))}
        out[r] = {"model": d["model"]["path"], "detector": det, "tracker": trk}
    return out


def markdown(res: dict) -> str:
    lines = ["## Detector (evaluate_model, gate 1 m)", "",
             "| recipe | split | images | labels | recall@1m | recall@2m | precision | "
             "pos. median / p95 m | \\|Δψ\\| median / p95 ° | flips |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r, v in res.items():
        for g in (*GROUPS, *sorted(k for k in v["detector"] if k not in GROUPS)):
            m = v["detector"][g]
            name = f"**{g}**" if g in GROUPS else g
            lines.append(f"| {r} | {name} | {m['images']} | {m['labels']} | "
                         f"{m['recall_1m']:.3f} | {m['recall_2m']:.3f} | {m['precision']:.3f} | "
                         f"{m['pos_median_m']:.3f} / {m['pos_p95_m']:.3f} | "
                         f"{m['yaw_median_deg']:.2f} / {m['yaw_p95_deg']:.1f} | "
                         f"{100 * m['flips']:.1f} % |")
    lines += ["", "## Detector + tracker (bag_tool eval, 2 m gate)", "",
              "| recipe | run | precision | recall | pos. median m | \\|Δψ\\| median ° | "
              "\\|Δv\\| median m/s | id switches |", "|---|---|---|---|---|---|---|---|"]
    for r, v in res.items():
        for run, m in v["tracker"].items():
            lines.append(f"| {r} | {run} | {m['precision']:.3f} | {m['recall']:.3f} | "
                         f"{m['pos_median_m']:.3f} | {m['yaw_median_deg']:.2f} | "
                         f"{m['speed_median_mps']:.2f} | {m['id_switches']} |")
    return "\n".join(lines) + "\n"


def figure(res: dict, path: Path, keys: list[str], title: str, floor: float) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    w = 0.8 / len(res)
    for i, (r, v) in enumerate(res.items()):
        xs = [k + i * w for k in range(len(keys))]
        axes[0].bar(xs, [v["detector"][k]["recall_1m"] for k in keys], w, label=f"recipe {r}")
        axes[1].bar(xs, [v["detector"][k]["pos_median_m"] for k in keys], w, label=f"recipe {r}")
    for ax, name, where in zip(axes, ("recall within 1 m", "median position error (m)"),
                               ("lower left", "upper left"), strict=True):
        ax.set_xticks([k + 0.4 - w / 2 for k in range(len(keys))], keys, rotation=45)
        ax.set_title(name)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(loc=where, fontsize=8)
    axes[0].axhline(floor, color="k", lw=0.8, ls="--")  # issue 11's recall floor for the site
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--recipes", nargs="+", default=["A", "B"])
    p.add_argument("--runs-dir", type=Path, default=Path("runs"))
    p.add_argument("--site", choices=sorted(SITES), default="standard")
    p.add_argument("--figure-recipes", nargs="+", default=None,
                   help="recipes drawn in the figure (default: all)")
    p.add_argument("--out", type=Path, default=HERE)
    a = p.parse_args()
    res = collect(a.runs_dir, a.recipes)
    keys, title, suffix, floor = SITES[a.site]
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / f"results{suffix}.json").write_text(json.dumps(res, indent=1) + "\n")
    (a.out / f"results{suffix}.md").write_text(markdown(res))
    shown = {r: res[r] for r in (a.figure_recipes or res)}
    figure(shown, a.out / f"fig_recall{suffix}.png", keys, title, floor)
    print(markdown(res))


if __name__ == "__main__":
    main()
