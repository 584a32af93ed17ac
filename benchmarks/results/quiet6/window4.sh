#!/usr/bin/env bash
# issue 13, sixth set, quiet window 4: the eval vs bare again (final code, warm-up included),
# now with the CPU core-ms a frame and the cores kept busy of every variant (bench_eval's new
# columns): is the eval's model pass short of CPU or waiting? From the repository root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet6/window4.sh
source env.sh >/dev/null 2>&1
R=benchmarks/results/quiet6
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 5 2>&1 | grep -v Warn; L; } > $R/w4_eval.log 2>&1
echo done
