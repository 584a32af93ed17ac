#!/usr/bin/env bash
# The end-to-end comparison as a fine-tuning (issue 12, fifth session): both arms start from the
# same ground-plane model that never saw this site's labels (issue 11's held-out-site twin-only
# recipe C, runs/ho_c2/best.pt from `benchmarks/twin/run_experiment.sh train_ho`) and fine-tune
# on the site's own drone labels, exact or extracted; the same images, split, seeds and epochs.
# Seed by seed, each arm is trained and then evaluated, so an interrupted run leaves whole
# pairs; rerunning resumes (train --resume, finished steps skipped). From the repository root
# after `source env.sh`, once `run_e2e.py --steps data uav datasets` has run:
#   benchmarks/uav_e2e/run_finetune.sh [SEED...]        (default seeds: 0 1)
set -euo pipefail
WEIGHTS=${WEIGHTS:-runs/ho_c2/best.pt}
EPOCHS=${EPOCHS:-5}
common=(--tag ft_ho_c2 --weights "$WEIGHTS" --freeze 2 --imgsz 320 --epochs "$EPOCHS"
        --batch 16 --nominal-batch 16 --lr0 0.01 --warmup-epochs 0.5 --yaw-encoding wrapped
        --max-train 0 --max-val 0)
seeds=("$@"); [[ ${#seeds[@]} -gt 0 ]] || seeds=(0 1)
for seed in "${seeds[@]}"; do
  for arm in exact extracted; do
    python benchmarks/uav_e2e/run_e2e.py --steps train eval --arms "$arm" --seeds "$seed" \
        "${common[@]}"
  done
done
python benchmarks/uav_e2e/run_e2e.py --steps summary --seeds "${seeds[@]}" "${common[@]}"
