#!/usr/bin/env bash
# The end-to-end comparison as a fine-tuning (issue 12, fifth session): both arms start from the
# same ground-plane model that never saw this site's labels (issue 11's held-out-site twin-only
# recipe C, runs/ho_c2/best.pt from `benchmarks/twin/run_experiment.sh train_ho`) and fine-tune
# on the site's own drone labels, exact or extracted; the same images, split, seeds and epochs.
# Seed by seed, each arm is trained and then evaluated, so an interrupted run leaves whole
# pairs; rerunning resumes (train --resume, finished steps skipped). Then a second stage: each
# arm of the seeds in CONT_SEEDS goes on from its own model for CONT_EPOCHS more epochs at a
# lower rate (does the comparison hold as the training goes on?). From the repository root
# after `source env.sh`, once `run_e2e.py --steps data uav datasets` has run:
#   benchmarks/uav_e2e/run_finetune.sh [SEED...]        (default seeds: 0 1)
#   STAGE=pairs|continue|all (default all), CONT_SEEDS (default 0), CONT_EPOCHS (default 2)
set -euo pipefail
WEIGHTS=${WEIGHTS:-runs/ho_c2/best.pt}
EPOCHS=${EPOCHS:-5}
STAGE=${STAGE:-all}
e2e=(python benchmarks/uav_e2e/run_e2e.py)
same=(--freeze 2 --imgsz 320 --batch 16 --nominal-batch 16 --yaw-encoding wrapped
      --max-train 0 --max-val 0)
first=(--tag ft_ho_c2 --weights "$WEIGHTS" --epochs "$EPOCHS" --lr0 0.01 --warmup-epochs 0.5
       "${same[@]}")
read -r -a cont_seeds <<< "${CONT_SEEDS:-0}"
CONT_EPOCHS=${CONT_EPOCHS:-2}
second=(--tag "ft_ho_c2_plus$CONT_EPOCHS" --continue-from ft_ho_c2 --epochs "$CONT_EPOCHS"
        --lr0 0.003 --warmup-epochs 0.2 "${same[@]}")
seeds=("$@"); [[ ${#seeds[@]} -gt 0 ]] || seeds=(0 1)

# pairs N SEED... -- OPTION...: each seed's two arms trained then evaluated, then the summary
pairs() {
  local n=$1; shift
  local run_seeds=("${@:1:n}"); shift "$n"; shift   # the seeds, then "--"
  for seed in "${run_seeds[@]}"; do
    for arm in exact extracted; do
      "${e2e[@]}" --steps train eval --arms "$arm" --seeds "$seed" "$@"
    done
  done
  "${e2e[@]}" --steps summary --seeds "${run_seeds[@]}" "$@"
}

[[ $STAGE == continue ]] || pairs "${#seeds[@]}" "${seeds[@]}" -- "${first[@]}"
[[ $STAGE == pairs ]] || pairs "${#cont_seeds[@]}" "${cont_seeds[@]}" -- "${second[@]}"
