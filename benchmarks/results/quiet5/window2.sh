#!/usr/bin/env bash
# issue 13, fifth set, quiet window 2: the default node at 30 Hz as a `detector` process, its
# executor single_threaded vs events interleaved (2 x 30 s each). From the repository root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet5/window2.sh
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet5
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_node.py --mode processes --rates 30 30 --duration-s 30 --executors single_threaded events --out $R/node_executors${RUN:-}.json 2>&1 | grep -v '^{'; L; } > $R/w2_node_executors${RUN:-}.log 2>&1
echo done
