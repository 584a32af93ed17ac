"""Paired check of the end-to-end comparison (issue 12): the two arms' test_in position errors
on the SAME exact labels (those both models of a training seed match within 1 m), and recall
near the labels' area edge (within 5 m of x, y = -15 / 40 m) and inside it.

The summary's median position error is over each model's own matches; this says whether a
difference between the arms is a selection effect (one model finding harder vehicles) or holds
label by label. Prints the figures; run from the repository root after `source env.sh`:

    nice -n 10 python benchmarks/uav_e2e/paired_labels.py [--design DIR] [--seeds 0 1]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from roadside_perception.detector import GroundPlaneDetector
from roadside_perception.evaluation.detection import (
    _check_manifest,
    _det_array,
    _load_image,
    _load_labels,
    _objects,
    _select,
)
from roadside_perception.evaluation.matching import match_frame
from roadside_perception.ground_truth.manifest import load_manifest
from roadside_perception.model.weights import load_checkpoint


def errors(model: Path, ds: Path) -> tuple[dict, dict]:
    """{(image, label index): position error m or None (missed)}, {same key: label x, y}."""
    man = load_manifest(ds)
    items = list(_select(man, "test_in", None))
    det = GroundPlaneDetector(load_checkpoint(model), device="cpu", conf_threshold=0.25,
                              backend="torch")
    grid = _check_manifest(man, det)
    err: dict = {}
    xy: dict = {}
    for s in range(0, len(items), 8):
        chunk = items[s:s + 8]
        for it, d in zip(chunk, det.detect([_load_image(man.root, it) for it in chunk]),
                         strict=True):
            lab, _, _ = _load_labels(man.root, it, grid, man.size_norm_m)
            dd = _det_array(d)
            for j in range(len(lab)):
                err[(it.file, j)] = None
                xy[(it.file, j)] = tuple(lab[j, :2])
            for i, j in match_frame(_objects(dd), _objects(lab), gate_m=1.0).pairs:
                err[(it.file, j)] = float(np.hypot(*(dd[i, :2] - lab[j, :2])))
    return err, xy


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--design", type=Path, default=Path("data/uav_e2e/all_right/ft_ho_c2"))
    p.add_argument("--data", type=Path, default=Path("data/uav_e2e/all_right/ds_exact"))
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    a = p.parse_args()
    for sd in a.seeds:
        ex, xy = errors(a.design / f"train_exact_s{sd}" / "best.pt", a.data)
        xt, _ = errors(a.design / f"train_extracted_s{sd}" / "best.pt", a.data)
        keys = list(ex)
        both = [k for k in keys if ex[k] is not None and xt[k] is not None]
        only_e = [k for k in keys if ex[k] is not None and xt[k] is None]
        only_x = [k for k in keys if xt[k] is not None and ex[k] is None]
        me, mx = np.median([ex[k] for k in both]), np.median([xt[k] for k in both])
        print(f"seed {sd}: {len(keys)} test_in labels, matched by both models {len(both)}: "
              f"position median exact {me:.3f} m, extracted {mx:.3f} m (ratio {mx / me:.3f}); "
              f"only the exact model {len(only_e)} "
              f"(median {np.median([ex[k] for k in only_e]):.3f}), "
              f"only the extracted model {len(only_x)} "
              f"(median {np.median([xt[k] for k in only_x]):.3f})")

        def edge(k: tuple, xy: dict = xy) -> bool:
            x, y = xy[k]
            return bool(x < -10 or x > 35 or y < -10 or y > 35)

        for name, sel in (("within 5 m of the labels' area edge", True), ("inside", False)):
            kk = [k for k in keys if edge(k) == sel]
            bb = [k for k in both if edge(k) == sel]
            print(f"  {name}: {len(kk)} labels; recall within 1 m exact "
                  f"{np.mean([ex[k] is not None for k in kk]):.3f}, extracted "
                  f"{np.mean([xt[k] is not None for k in kk]):.3f}; matched by both {len(bb)}: "
                  f"position median exact {np.median([ex[k] for k in bb]):.3f} m, extracted "
                  f"{np.median([xt[k] for k in bb]):.3f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
