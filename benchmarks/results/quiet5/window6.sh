#!/usr/bin/env bash
# issue 13, fifth set, quiet window 6 (= window 5 again: the final code): the default node (single_threaded executor, reduced
# decode, stacked IMM) at 30 Hz for 60 s as a `detector` process, three runs (bare blocks of
# 90 + 90 frames). From the repository root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet5/window6.sh
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet5
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
for k in 1 2 3; do
  { L; python benchmarks/bench_node.py --mode processes --rates 30 --duration-s 60 --out $R/node_30hz_60s_run${k}c.json 2>&1 | grep -v '^{'; L; } > $R/w6_node_30hz_run$k.log 2>&1
done
echo done
