#!/usr/bin/env bash
# issue 13, fourth set, quiet window 2: tracker CPU before (bfeda65) / after the tracker changes,
# stage budget and eval vs bare again. Run from the repository root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet4/window2.sh
source env.sh >/dev/null 2>&1
R=benchmarks/results/quiet4
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_tracker_cost.py --code bfeda65 --repeats 3 --inner 2 /tmp/w13/s1_r5 bags/sample bags/turns 2>&1 | grep -v Warn; L; } > $R/w2_tracker.log 2>&1
{ L; python benchmarks/bench_eval_stages.py --run /tmp/w13/s1_r5 --model models/default.pt --repeats 3 2>&1 | grep -v Warn; L; } > $R/w2_stages.log 2>&1
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 5 2>&1 | grep -v Warn; L; } > $R/w2_eval.log 2>&1
echo done
