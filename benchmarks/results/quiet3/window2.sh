#!/usr/bin/env bash
# issue 13, quiet window 2: bag_tool eval vs bare batched inference (all variants interleaved),
# the node in one process (composition) at 30 Hz. Run from the repository root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet3/window2.sh
# (the eval run needs: synth --run-dir /tmp/w13/s1_r5 --scenarios 1 --runs 5 --start-s 4 --duration-s 20)
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet3
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 3 2>&1 | grep -v Warn; L; } > $R/w2_eval.log 2>&1
{ L; python benchmarks/bench_node.py --mode inprocess --rates 30 --duration-s 60 --out $R/node_30hz_inprocess.json 2>&1 | grep -v '^{'; L; } > $R/w2_node_30hz_inprocess.log 2>&1
echo done
