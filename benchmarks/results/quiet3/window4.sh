#!/usr/bin/env bash
# issue 13, quiet window 4: does the node's RSS stop growing? one detector process at 30 Hz for
# 150 s (slope over the second half = after ~2250 frames). Run from the repository root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet3/window4.sh
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet3
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_node.py --mode processes --rates 30 --duration-s 150 --out $R/node_30hz_150s_processes.json 2>&1 | grep -v '^{'; L; } > $R/w4_node_30hz_150s.log 2>&1
echo done
