#!/usr/bin/env bash
# issue 13, sixth set, quiet window 3: the eval vs bare after run_eval warms the perception up
# before timing the model pass (first inference of a full batch, first-use imports; window 2
# measured the same code without it). From the repository root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet6/window3.sh
source env.sh >/dev/null 2>&1
R=benchmarks/results/quiet6
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 7 2>&1 | grep -v Warn; L; } > $R/w3_eval.log 2>&1
echo done
