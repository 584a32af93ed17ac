#!/usr/bin/env bash
# issue 13, fourth set, quiet window 3: the default node (reduced-scale decode, cheaper tracker)
# at 30 Hz for 60 s as a `detector` process, three runs; the eval model pass's CPU vs bare.
# Run from the repository root:  /work/notes/quiet_window.sh benchmarks/results/quiet4/window3.sh
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet4
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
for k in 1 2 3; do
  { L; python benchmarks/bench_node.py --mode processes --rates 30 --duration-s 60 --out $R/node_30hz_60s_run$k.json 2>&1 | grep -v '^{'; L; } > $R/w3_node_30hz_run$k.log 2>&1
done
echo done
