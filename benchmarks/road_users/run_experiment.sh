#!/usr/bin/env bash
# Road-user class head (issue 17): the exact commands behind benchmarks/road_users/ (run from
# the repository root after `source env.sh`). Each step skips work already done (synth and
# make_dataset skip complete runs; training resumes from OUT/last.pt), so the script can be
# rerun after an interruption.  DATA (default data/road_users) and RUNS (default runs) say
# where the rendered runs / datasets and the training runs go.
set -euo pipefail
STEP=${1:-all}
DATA=${DATA:-data/road_users}
RUNS=${RUNS:-runs}
rp() { nice -n "${NICE:-5}" ros2 run roadside_perception "$@"; }
# stage OUT WEIGHTS FREEZE EPOCHS LR0 WARMUP: a class-head fine-tuning stage on $DATA/$DS (default
# ds_cls) at $IMGSZ px (default 320), resumed from OUT/last.pt when it exists (EPOCHS then only
# overrides the epoch count)
stage() {
  if [[ -f $1/last.pt ]]; then
    rp train --resume "$1/last.pt" --epochs "$4"
  else
    rp train --data "$DATA/${DS:-ds_cls}" --weights "$2" --road-user-classes --freeze "$3" \
        --imgsz "${IMGSZ:-320}" --epochs "$4" --batch 32 --lr0 "$5" --warmup-epochs "$6" \
        --max-val-images 400 --workers 1 --yaw-encoding wrapped --out "$1" \
        ${MAX_TRAIN:+--max-train-images "$MAX_TRAIN"}
  fi
}

if [[ $STEP == data || $STEP == all ]]; then
  # the paper's runs (standard look, the five flown vehicles) with sidewalk pedestrians, and
  # the in-context test runs once more without them (for the precision comparison)
  rp synth --out "$DATA/flown" --scenarios 1 2 3 4 --runs 1 2 3 4 5 --distractors
  rp synth --out "$DATA/plain" --scenarios 1 2 4 --runs 5
  # twin runs of the standard site: random traffic, catalogue and look, with walkers,
  # crossers (waiting at the kerb, then crossing) and cyclists; 30 s at 2 fps
  rp synth --out "$DATA/twin" --traffic random --look random --distractors --runs 1-60 \
      --duration-s 30 --fps 2
  # a road-user test set the model never trains on: random traffic with the STANDARD look
  # (scenario 19), pedestrians, crossers and cyclists
  rp synth --out "$DATA/vru_test" --traffic random --scenarios 19 --distractors --runs 1-6 \
      --duration-s 20 --fps 5
  # tuning runs for post-processing / tracker settings (fourth session): never trained on,
  # never reported in the tables (scenario 21)
  rp synth --out "$DATA/tune" --traffic random --scenarios 21 --distractors --runs 1-3 \
      --duration-s 20 --fps 5
fi

if [[ $STEP == data5 || $STEP == all ]]; then
  # fifth session: 100 new twin runs with the 'site' pedestrian layout (walkers and groups on
  # every sidewalk out to the grid, far and at the image sides; crossers wait 0-4 s; 2-5
  # cyclists), run numbers 61-160 so that no name repeats the first twin's
  rp synth --out "$DATA/twin_site" --traffic random --look random --distractors \
      --vru-layout site --runs 61-160 --duration-s 30 --fps 2
fi

if [[ $STEP == dataset || $STEP == all ]]; then
  # train/val: scenarios 1, 2, 4 runs 1-4 (the paper's split) + every twin run; test_in:
  # runs 5; test_out: scenario 3.  Every label carries its class (7th token).
  rp make_dataset --runs "$DATA"/flown/s*_r* "$DATA"/twin/s10_r* --out "$DATA/ds_cls" \
      --train-all-scenarios 10 --road-user-classes
  rp make_dataset --runs "$DATA"/vru_test/s19_r* --out "$DATA/ds_vru_test" \
      --test-out-scenarios 19 --road-user-classes    # all test_out
fi

if [[ $STEP == dataset5 || $STEP == all ]]; then
  # the flown runs as in ds_cls (same train/val/test split: runs 5 test_in, scenario 3
  # test_out) + the site-layout twin runs instead of the first twin's (whose crossers stood at
  # the corners for half a run: the phantoms' place prior)
  rp make_dataset --runs "$DATA"/flown/s*_r* "$DATA"/twin_site/s10_r* --out "$DATA/ds_site" \
      --train-all-scenarios 10 --road-user-classes
fi

if [[ $STEP == train || $STEP == all ]]; then
  # from the bundled vehicle-only model (recipe A): the head is transferred per anchor (box
  # rows of the nearest anchor, class logits new), the paper's freeze point (layers 1-2)
  stage "$RUNS/road_users" models/default.pt 2 "${EPOCHS:-8}" 0.004 0.5
fi

if [[ $STEP == train2 || $STEP == all ]]; then
  # stage 2. After stage 1 (run here for 3 of its 8 planned epochs, see README) the vehicle and
  # class rows had learned, but the new person anchor's objectness had only risen from the prior
  # 0.005 to 0.017 at pedestrian cells (a new objectness row learns slowly at lr 0.004 under the
  # mean BCE over every cell): the paper's lr0 0.01, backbone frozen (paper layers 1-10: the
  # vehicle features stay, and an epoch is cheaper), from stage 1's best weights.
  stage "$RUNS/road_users2" "$RUNS/road_users/best.pt" 10 "${EPOCHS2:-4}" 0.01 0.3
fi

if [[ $STEP == train3 || $STEP == all ]]; then
  # stage 3: stage 2 ended with the pedestrian objectness still rising and the validation loss
  # still falling; 4 more epochs from its best (backbone frozen, lr0 0.005)
  stage "$RUNS/road_users3" "$RUNS/road_users2/best.pt" 10 "${EPOCHS3:-4}" 0.005 0.2
fi

if [[ $STEP == train4 || $STEP == all ]]; then
  # stage 4 (fourth session): the diagnosis (diagnose.py) put R3's pedestrian misses at the
  # objectness (best candidate below conf, or none), not at the NMS, the class or the tracker,
  # and mostly on small far pedestrians near the image sides: the features, not the head, so
  # the backbone is unfrozen (the paper's freeze 2) for 3 epochs from R3 at stage 1's lr0.
  # The CPU is shared with another training at nice 15 (~10 % of a core): a seeded subset of
  # 1,200 train images per epoch, so that epochs (and checkpoints) finish within 40 min
  MAX_TRAIN=${MAX_TRAIN:-1200} stage "$RUNS/road_users4" "$RUNS/road_users3/best.pt" 2 \
      "${EPOCHS4:-3}" 0.004 0.2
fi

if [[ $STEP == train5 || $STEP == all ]]; then
  # stage 5 (fifth session, the CPU to itself): from R3, backbone unfrozen (freeze 2), on the
  # site-layout dataset; 320 px like R3 (a 480 px input makes the head learn its image-to-ground
  # mapping again: issue 11 measured box loss 10.7 at 480 vs 0.8 at 320 from a 320 px model).
  # Started for 8 epochs; after epoch 4 resumed for 6 (the session's time limit at 6-9 img/s;
  # the linear lr decay then ends at epoch 6): EPOCHS5=8 to epoch 4, then EPOCHS5=6 repeats it
  DS=ds_site stage "$RUNS/road_users5" "$RUNS/road_users3/best.pt" 2 "${EPOCHS5:-6}" 0.004 0.2
fi

if [[ $STEP == diagnose6 || $STEP == all ]]; then
  # sixth session: where duplicate / phantom pedestrian tracks are born and what fixes them,
  # chosen on tuning runs only: the three first-layout ones (s21 r1-3) and three new ones
  # with the site layout's groups (s21 r4-6, 20 s at 5 fps, 81 s to render)
  rp synth --out "$DATA/tune_site" --traffic random --scenarios 21 --distractors \
      --vru-layout site --runs 4-6 --duration-s 20 --fps 5
  tune=("$DATA"/tune/s21_r{1,2,3} "$DATA"/tune_site/s21_r{4,5,6})
  d6() { tag=$1; shift; python benchmarks/road_users/diagnose.py "${tune[@]}" \
      --model "$RUNS/road_users5/best.pt" --out "$RUNS/diagnosis6_tune" --tag "_$tag" "$@"; }
  # as run, every setting spelled out (the defaults changed during the session: diagnose.py
  # now runs the new ones, VRU acceleration 0.2, VRU births from 0.5, VRUs reported from 0.15)
  old="vru_birth_min_score=0"; c25=vru_conf_threshold=0.25
  a5=vru_accel_std_mps2=0.5; a2=vru_accel_std_mps2=0.2
  d6 base --detector $c25 --tracker $a5 $old
  for r in 5 6 7 8; do d6 nms0$r --detector vru_nms_radius_m=0.$r $c25 --tracker $a5 $old; done
  d6 b40 --detector $c25 --tracker vru_birth_min_score=0.4 $a5
  d6 b50 --detector $c25 --tracker vru_birth_min_score=0.5 $a5
  d6 nms05_b40 --detector vru_nms_radius_m=0.5 $c25 --tracker vru_birth_min_score=0.4 $a5
  d6 nms05_b40_c15 --detector vru_nms_radius_m=0.5 vru_conf_threshold=0.15 \
      --tracker vru_birth_min_score=0.4 $a5
  d6 acc02 --detector $c25 --tracker $a2 $old
  d6 nms05_w --detector vru_nms_radius_m=0.5 vru_merge=True $c25 --tracker $a2 $old
  d6 nms07_w --detector vru_nms_radius_m=0.7 vru_merge=True $c25 --tracker $a2 $old
  d6 bgate9 --detector $c25 --tracker vru_birth_gate_chi2=9.21 $a2 $old
  d6 b40_c15 --detector vru_conf_threshold=0.15 --tracker vru_birth_min_score=0.4 $a2
  d6 b40_a --detector $c25 --tracker vru_birth_min_score=0.4 $a2
  d6 b40_c20 --detector vru_conf_threshold=0.2 --tracker vru_birth_min_score=0.4 $a2
  d6 b50_c15 --detector vru_conf_threshold=0.15 --tracker vru_birth_min_score=0.5 $a2  # chosen
  python benchmarks/road_users/tune_table.py "$RUNS/diagnosis6_tune" base nms05 nms06 nms07 \
      nms08 b40 b50 nms05_b40 nms05_b40_c15 acc02 nms05_w nms07_w bgate9 b40_c15 b40_a \
      b40_c20 b50_c15 > benchmarks/road_users/diagnosis/R5/tune_settings.md
  # the vehicle figures of the cross-category rule (a VRU inside a vehicle: the more
  # confident stays) on the same tuning runs, tracked (bag_tool eval's code)
  python benchmarks/road_users/sweep_vru.py --model "$RUNS/road_users5/best.pt" \
      --out "$RUNS/sweep6_cross" --runs "${tune[@]}" --setting base \
      --setting cross_score det:cross_category=score
fi

if [[ $STEP == data6 ]]; then
  # sixth session (written, not run: no training slot): 100 twin runs of the 'site_waits'
  # layout (the site pedestrians + 1-3 crossers waiting 8-30 s at kerbs drawn over every
  # crosswalk end: s19_r1's waiting crossers regressed with the site layout's 0-4 s waits),
  # runs 161-260 (no name repeats). ~8 min in two processes (as data5)
  rp synth --out "$DATA/twin_waits" --traffic random --look random --distractors \
      --vru-layout site_waits --runs 161-260 --duration-s 30 --fps 2
fi

if [[ $STEP == dataset6 ]]; then
  # the flown runs as in ds_cls / ds_site (same test_in / test_out) + both site twins:
  # ~11,500 train / 2,900 val images
  rp make_dataset --runs "$DATA"/flown/s*_r* "$DATA"/twin_site/s10_r* "$DATA"/twin_waits/s10_r* \
      --out "$DATA/ds_waits" --train-all-scenarios 10 --road-user-classes
fi

if [[ $STEP == train6 ]]; then
  # sixth session's plan for the next training (written, NOT run). 480 px input: s2_r5's far
  # pedestrians are 8-12 px tall at 320 px and all missed (diagnosis/R5); the camera gives
  # 640x480, so 480 px keeps all its rows, and P3's ground cells shrink from 1.6 m to 1.07 m
  # (two people 0.8 m apart then share a person anchor less often: sixth-session duplicate
  # diagnosis). From R5, the recipe that relearned the image-to-ground mapping at 480 px in
  # benchmarks/twin (C480 -> C480b): 6 epochs freeze 2 at lr0 0.01 (the box loss starts near
  # 10 at a new input size), then 3 epochs at lr0 0.004 from its best.
  # Expected cost: ~11,500 train images x 9 epochs ~ 104,000 images: on this machine's two
  # shared cores at 480 px (5-8 img/s measured for C480) ~4-6 h; on one GPU (batch 32, data
  # loading the limit) well under an hour. Then `eval` with EVAL_MODELS=R6 / R6b (add their
  # paths below) and `diagnose6`-style runs of diagnose.py and sweep_vru.py on the tune runs.
  IMGSZ=480 DS=ds_waits stage "$RUNS/road_users6" "$RUNS/road_users5/best.pt" 2 \
      "${EPOCHS6:-6}" 0.01 0.5
  IMGSZ=480 DS=ds_waits stage "$RUNS/road_users6b" "$RUNS/road_users6/best.pt" 2 \
      "${EPOCHS6B:-3}" 0.004 0.2
fi

if [[ $STEP == train6a ]]; then
  # seventh session, the part of train6 that fits one CPU training slot (~95 min wall on the two
  # shared cores, 5-8 img/s at 480 px, paused by other engineers' timing windows): 480 px from R5
  # as in train6, freeze 2, lr0 0.01, but 5 epochs of a seeded 4,500-image subset of ds_waits
  # (22,500 images). Why 480 px and not 320 px: the box loss at a new input size comes down
  # within that many images (benchmarks/twin C480: 6 epochs x 4,800 twin images, val box
  # 2.85 -> 1.16, and at epoch 3 = 14,400 images it already beat the 320 px model on the dense
  # runs, 0.70 vs 0.60 within 1 m), and 320 px cannot fix s2_r5's far pedestrians (8-12 px tall)
  # or the 1.6 m P3 cells behind the duplicates. train6 stays the plan for a GPU session.
  # As run: other engineers' timing windows paused it 4 times, so after epoch 2 it was resumed
  # with EPOCHS6A=4 (the linear lr decay then ends at epoch 4; 18,000 images): EPOCHS6A=5 to
  # epoch 2, then EPOCHS6A=4 repeats it. Measured worse than R5, not adopted (README)
  IMGSZ=480 DS=ds_waits MAX_TRAIN=${MAX_TRAIN:-4500} stage "$RUNS/road_users6a" \
      "$RUNS/road_users5/best.pt" 2 "${EPOCHS6A:-5}" 0.01 0.5
fi

if [[ $STEP == tune7_bike ]]; then
  # seventh session: the cyclists' own tracker settings (TrackerConfig.vru_bicycle_*) on ten
  # tuning runs (s21 r1-6 as in diagnose6 + r7-10, site layout, 100 s to render), R5's
  # detections; every setting spelled out (base = the sixth session's defaults: birth 0.5)
  rp synth --out "$DATA/tune_site" --traffic random --scenarios 21 --distractors \
      --vru-layout site --runs 7-10 --duration-s 20 --fps 5
  tune=("$DATA"/tune/s21_r{1,2,3} "$DATA"/tune_site/s21_r{4,5,6,7,8,9,10})
  b=trk:vru_bicycle_; b5=${b}birth_min_score=0.5
  python benchmarks/road_users/sweep_vru.py --model "$RUNS/road_users5/best.pt" \
      --out "$RUNS/sweep7_bike" --runs "${tune[@]}" --setting base $b5 \
      --setting bsep10 ${b}birth_min_separation_m=1.0 $b5 --setting bbirth04 ${b}birth_min_score=0.4 \
      --setting bbirth065 ${b}birth_min_score=0.65 --setting bgate9 ${b}gate_chi2=9.21 $b5 \
      --setting bgate25 ${b}gate_chi2=25 $b5 --setting binit4 ${b}init_speed_std_mps=4.0 $b5 \
      --setting bstop04 ${b}stop_enter_speed_mps=0.4 ${b}stop_exit_speed_mps=0.8 $b5 \
      --setting b065_i4 ${b}birth_min_score=0.65 ${b}init_speed_std_mps=4.0 \
      --setting b06_i4 ${b}birth_min_score=0.6 ${b}init_speed_std_mps=4.0 \
      --setting b06 ${b}birth_min_score=0.6 --setting i3 ${b}init_speed_std_mps=3.0 $b5
  python benchmarks/road_users/bike_table.py "$RUNS/sweep7_bike/sweep.json"   # chosen: bbirth065
fi

if [[ $STEP == coast7 ]]; then
  # seventh session: where s1_r5's vehicle false positives come from (fp_tracks.py, with and
  # without pedestrians), then TrackerConfig.coast_publish_min_hits (opt-in) chosen on the
  # tuning runs (tune7_bike's ten) and measured once on the test runs
  for r in flown/s1_r5 plain/s1_r5; do
    python benchmarks/road_users/fp_tracks.py "$DATA/$r" --model "$RUNS/road_users5/best.pt" \
        --out "$RUNS/fp7/${r%%/*}_s1_r5" --min-fp 5
  done
  c() { python benchmarks/road_users/sweep_vru.py --model "$RUNS/road_users5/best.pt" "$@"; }
  c --out "$RUNS/sweep7_coast" --runs "$DATA"/tune/s21_r{1,2,3} "$DATA"/tune_site/s21_r{4..10} \
      --setting base --setting coast5 trk:coast_publish_min_hits=5 \
      --setting coast10 trk:coast_publish_min_hits=10 --setting coast20 trk:coast_publish_min_hits=20
  for src in flown plain; do   # chosen: 10
    c --out "$RUNS/sweep7_coast_test_$src" --runs "$DATA/$src"/s{1,2,4}_r5 --setting base \
        --setting coast10 trk:coast_publish_min_hits=10
  done
  c --out "$RUNS/sweep7_coast_test_vru" --runs "$DATA"/vru_test/s19_r{1,2} --setting base \
      --setting coast10 trk:coast_publish_min_hits=10
fi

if [[ $STEP == diagnose || $STEP == all ]]; then
  # where R3 loses its pedestrians (diagnosis/), and the VRU settings on the tuning runs
  python benchmarks/road_users/diagnose.py "$DATA"/flown/s{1,2,4}_r5 "$DATA"/vru_test/s19_r{1,2} \
      --model "$RUNS/road_users3/best.pt" --out "$RUNS/diagnosis_R3"
  python benchmarks/road_users/sweep_vru.py --model "$RUNS/road_users3/best.pt" \
      --out "$RUNS/sweep_vru" --runs "$DATA"/tune/s21_r{1,2,3} --setting base \
      --setting bgate9 trk:vru_birth_gate_chi2=9.21 \
      --setting bgate9_byte10 trk:vru_birth_gate_chi2=9.21 det:vru_conf_threshold=0.1 \
      trk:vru_birth_min_score=0.25 \
      --setting bgate9_byte15 trk:vru_birth_gate_chi2=9.21 det:vru_conf_threshold=0.15 \
      trk:vru_birth_min_score=0.25 \
      --setting acc03 trk:vru_accel_std_mps2=0.3 --setting acc02 trk:vru_accel_std_mps2=0.2
fi

if [[ $STEP == diagnose5 || $STEP == all ]]; then
  # the same diagnosis for R5, and the VRU settings on the tuning runs (never the test runs)
  python benchmarks/road_users/diagnose.py "$DATA"/flown/s{1,2,4}_r5 "$DATA"/vru_test/s19_r{1,2} \
      --model "$RUNS/road_users5/best.pt" --out "$RUNS/diagnosis_R5"
  python benchmarks/road_users/sweep_vru.py --model "$RUNS/road_users5/best.pt" \
      --out "$RUNS/sweep_vru_R5" --runs "$DATA"/tune/s21_r{1,2,3} --setting base \
      --setting nms05 det:vru_nms_radius_m=0.5 \
      --setting byte10 det:vru_conf_threshold=0.1 trk:vru_birth_min_score=0.25 \
      --setting acc02 trk:vru_accel_std_mps2=0.2
  # the VRU detections never change the vehicle tracks (same detections, with / without them)
  python benchmarks/road_users/vehicle_tracks_check.py "$DATA"/flown/s{1,2,4}_r5 \
      "$DATA"/vru_test/s19_r{1,2} --model "$RUNS/road_users5/best.pt"
fi

if [[ $STEP == eval || $STEP == all ]]; then
  # A = the bundled vehicle-only model (the paper's head, the baseline); R = the class head.
  # BAG_RUNS limits the bag_tool eval runs (default: all eight), e.g. the plain runs only;
  # PARTS (default "detector bag") picks evaluate_model and / or the bag_tool evals
  for r in ${EVAL_MODELS:-A R R3}; do
    m=models/default.pt; [[ $r == R ]] && m=$RUNS/road_users2/best.pt
    [[ $r == R3 ]] && m=$RUNS/road_users3/best.pt
    [[ $r == R4 ]] && m=$RUNS/road_users4/best.pt
    [[ $r == R5 ]] && m=$RUNS/road_users5/best.pt
    # R5t: R5's checkpoint through the sixth session's post-processing / VRU tracker defaults
    [[ $r == R5t ]] && m=$RUNS/road_users5/best.pt
    [[ $r == R6 ]] && m=$RUNS/road_users6/best.pt
    [[ $r == R6b ]] && m=$RUNS/road_users6b/best.pt
    [[ $r == R6a ]] && m=$RUNS/road_users6a/best.pt
    # R5s: R5's checkpoint through the seventh session's code (cyclists' birth score 0.65)
    [[ $r == R5s ]] && m=$RUNS/road_users5/best.pt
    # R3t: R3's checkpoint through the fourth session's tracker (per-category R scale); At:
    # default.pt through the fifth session's code; R5t: R5 through the sixth's. Their detector
    # figures are R3's / A's / R5's (same checkpoint, same NMS): SKIP_DETECTOR=1 links them
    [[ $r == R3t ]] && m=$RUNS/road_users3/best.pt
    out=$RUNS/eval_road_users_$r
    if [[ ${PARTS:-detector bag} != *detector* ]]; then
      :   # PARTS=bag: the bag_tool evals only (e.g. in a second process beside PARTS=detector)
    elif [[ -n ${SKIP_DETECTOR:-} ]]; then
      mkdir -p "$out"
      from=R3; [[ $r == At ]] && from=A; [[ $r == R5t || $r == R5s ]] && from=R5
      for d in detector detector_vru_test; do
        [[ -e $out/$d ]] || ln -s "$RUNS/eval_road_users_$from/$d" "$out/$d"
      done
    else
      rp evaluate_model --data "$DATA/ds_cls" --model "$m" --splits test_in test_out \
          --out "$out/detector"
      rp evaluate_model --data "$DATA/ds_vru_test" --model "$m" --splits test_out \
          --out "$out/detector_vru_test"
    fi
    # the same in-context runs with (peds_) and without (plain_) pedestrians; vru_: random
    # traffic, standard look, crossers and cyclists
    [[ ${PARTS:-detector bag} == *bag* ]] || continue
    for name in ${BAG_RUNS:-peds_s1_r5 plain_s1_r5 peds_s2_r5 plain_s2_r5 peds_s4_r5 \
                            plain_s4_r5 vru_s19_r1 vru_s19_r2}; do
      case $name in
        peds_*) src=$DATA/flown/${name#peds_} ;;
        plain_*) src=$DATA/plain/${name#plain_} ;;
        vru_*) src=$DATA/vru_test/${name#vru_} ;;
        *) echo "unknown BAG_RUNS entry $name" >&2; exit 2 ;;
      esac
      rp bag_tool eval "$src" --model "$m" --no-figures --out "$out/bag/$name"
    done
  done
  python benchmarks/road_users/summarize.py --runs "$RUNS"
fi
