#!/usr/bin/env bash
# issue 13, sixth set, quiet window 1: tracker CPU of this checkout vs the session's start
# (b4794d0: per-track IMM, pixel-space noise geometry), then the eval vs bare. From the
# repository root:  /work/notes/quiet_window.sh benchmarks/results/quiet6/window1.sh
# Run on 0811aef: its bench_eval --switch-intervals (EvalConfig.switch_interval_s) was an
# experiment, removed after this window (no gain: 0.81x / 0.79x vs 0.85x without).
# /tmp/w13/s1_r5 = `synth --run-dir /tmp/w13/s1_r5 --scenarios 1 --runs 5 --start-s 4 --duration-s 20`
source env.sh >/dev/null 2>&1
R=benchmarks/results/quiet6
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_tracker_cost.py --code ${BEFORE:-b4794d0} --repeats 3 --inner 2 /tmp/w13/s1_r5 bags/sample bags/turns 2>&1 | grep -v Warn; L; } > $R/w1_tracker.log 2>&1
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 5 --switch-intervals 0.002 0.0005 2>&1 | grep -v Warn; L; } > $R/w1_eval.log 2>&1
echo done
