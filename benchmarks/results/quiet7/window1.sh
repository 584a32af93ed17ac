#!/usr/bin/env bash
# issue 13, seventh set, quiet window 1: the eval's model pass thread by thread (stall profile),
# main (staged: decode thread -> detect threads -> tracking) vs this branch (each batch decoded
# and detected in one pool thread), against bare; bench_eval's ratios; the node at 30 Hz, main
# vs this branch (hand-off to the idle worker), 30 s runs, two rounds. From the repository root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet7/window1.sh
# /tmp/w13/s1_r5 = `synth --run-dir /tmp/w13/s1_r5 --scenarios 1 --runs 5 --start-s 4 --duration-s 20`
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet7
BASE=${BASE:-45567bc}
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_eval_threads.py --run /tmp/w13/s1_r5 --code $BASE --repeats 4 2>&1 | grep -v Warn; L; } > $R/w1_threads.log 2>&1
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 3 2>&1 | grep -v Warn; L; } > $R/w1_eval.log 2>&1
for k in 1 2; do
  { L; python benchmarks/bench_node.py --mode processes --rates 30 --duration-s 30 --code $BASE worktree --out $R/w1_node_30hz_30s_round$k.json 2>&1 | grep -v '^{'; L; } > $R/w1_node_round$k.log 2>&1
done
echo done
