#!/usr/bin/env bash
# issue 13, fourth set, quiet window 4: bag_tool eval vs bare with the final code (tracker
# changes, shorter GIL switch interval during the model pass, and without it).
# Run from the repository root:  /work/notes/quiet_window.sh benchmarks/results/quiet4/window4.sh
source env.sh >/dev/null 2>&1
R=benchmarks/results/quiet4
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
# ran at 9723153 (the --switch-interval variant was removed after it):
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 6 --switch-interval 2>&1 | grep -v Warn; L; } > $R/w4_eval.log 2>&1
echo done
