#!/usr/bin/env bash
# issue 13, fifth set, quiet window 1: tracker CPU of this checkout vs main (before the stacked
# IMM), then the eval vs bare. Run from the repository root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet5/window1.sh
# /tmp/w13/s1_r5 = `synth --run-dir /tmp/w13/s1_r5 --scenarios 1 --runs 5 --start-s 4 --duration-s 20`
source env.sh >/dev/null 2>&1
R=benchmarks/results/quiet5
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_tracker_cost.py --code ${BEFORE:-main} --repeats 3 --inner 2 /tmp/w13/s1_r5 bags/sample bags/turns 2>&1 | grep -v Warn; L; } > $R/w1_tracker.log 2>&1
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 5 2>&1 | grep -v Warn; L; } > $R/w1_eval.log 2>&1
echo done
