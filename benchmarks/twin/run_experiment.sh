#!/usr/bin/env bash
# Site-twin experiment (issue 11): the exact commands behind benchmarks/twin/ (run from the
# repository root after `source env.sh`). Each step skips work already done, so the script can
# be rerun after an interruption; training resumes from runs/<recipe>/last.pt.
set -euo pipefail
STEP=${1:-all}
rp() { nice -n "${NICE:-5}" ros2 run roadside_perception "$@"; }

if [[ $STEP == data || $STEP == all ]]; then
  # "flown" data: the paper's experiment as the UAV would record it (standard look)
  rp synth --out data/runs --seed 0
  rp make_dataset --runs data/runs/s*_r* --out data/dataset
  # the twin: random traffic over every legal movement, randomised catalogue and look,
  # pedestrians and cyclists as unlabelled distractors; 30 s at 2 fps per run.
  # (issue 11's run stopped the generator after the first 50 complete runs to leave the CPU
  # to training; make_dataset below takes only complete runs)
  rp synth --out data/twin --traffic random --look random --distractors --runs 1-150 \
      --duration-s 30 --fps 2 || true
  twin=$(for d in data/twin/s10_r*; do [[ -f $d/run.json ]] && echo "$d"; done | sort -V | head -n "${TWIN_RUNS:-50}")
  # recipe B's training data: flown train/val runs (s1, s2, s4 runs 1-4) + twin runs
  rp make_dataset --runs data/runs/s[124]_r[1-4] $twin --out data/mixed --train-all-scenarios 10
fi

if [[ $STEP == train_b || $STEP == all ]]; then
  # recipe B: start from recipe A (models/default.pt = flown-only training), fine-tune on
  # mixed batches of flown + twin images
  if [[ -f runs/recipe_b/last.pt ]]; then
    rp train --resume --out runs/recipe_b ${EPOCHS:+--epochs $EPOCHS}
  else
    # sized for the shared 2-core CPU of issue 11's session (measured 0.5 img/s at a load
    # average of 16 with the full recipe): the backbone frozen (paper layers 1-10: no backward
    # through it), a seeded subset of the mixed training split, 2 epochs
    rp train --data data/mixed --weights models/default.pt --freeze 10 --imgsz 320 \
        --epochs "${EPOCHS:-2}" --batch 32 --lr0 0.004 --warmup-epochs 0.3 \
        --max-train-images "${MAX_TRAIN:-3000}" --max-val-images 300 --workers 1 \
        --yaw-encoding wrapped --out runs/recipe_b
  fi
fi

if [[ $STEP == train_b2 || $STEP == all ]]; then
  # recipe B, stage 2: from stage 1's best weights, the paper's freeze point (layers 1-2) again,
  # every mixed training image, a fresh warm-up and linear decay
  if [[ -f runs/recipe_b2/last.pt ]]; then
    rp train --resume --out runs/recipe_b2 ${EPOCHS2:+--epochs $EPOCHS2}
  else
    rp train --data data/mixed --weights runs/recipe_b/best.pt --freeze 2 --imgsz 320 \
        --epochs "${EPOCHS2:-5}" --batch 32 --lr0 0.004 --warmup-epochs 0.5 \
        --max-val-images 300 --workers 1 --yaw-encoding wrapped --out runs/recipe_b2
  fi
fi

if [[ $STEP == eval || $STEP == all ]]; then
  # A = the bundled model before this experiment (copied to runs/recipe_a.pt), B = recipe B
  [[ -f runs/recipe_a.pt ]] || cp models/default.pt runs/recipe_a.pt
  for r in A B; do
    m=runs/recipe_a.pt; [[ $r == B ]] && m=runs/recipe_b2/best.pt
    rp evaluate_model --data data/dataset --model "$m" --splits test_in test_out \
        --out "runs/eval_$r"
    for run in s1_r5 s2_r5 s4_r5 s3_r1; do
      rp bag_tool eval "data/runs/$run" --model "$m" --no-figures \
          --out "runs/eval_$r/bag_eval/$run"
    done
  done
  python benchmarks/twin/summarize.py --recipes A B
fi
