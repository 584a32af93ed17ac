#!/usr/bin/env bash
# issue 13, fourth set, quiet window 1: per-stage CPU of the eval's model pass, and bag_tool eval
# vs bare batched inference (full-size vs reduced-scale JPEG decode). Run from the repository
# root:  /work/notes/quiet_window.sh benchmarks/results/quiet4/window1.sh
# (/tmp/w13/s1_r5: synth --run-dir /tmp/w13/s1_r5 --scenarios 1 --runs 5 --start-s 4 --duration-s 20)
source env.sh >/dev/null 2>&1
R=benchmarks/results/quiet4
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_eval_stages.py --run /tmp/w13/s1_r5 --model models/default.pt --repeats 3 2>&1 | grep -v Warn; L; } > $R/w1_stages.log 2>&1
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 5 2>&1 | grep -v Warn; L; } > $R/w1_eval.log 2>&1
echo done
