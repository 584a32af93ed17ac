#!/usr/bin/env bash
# issue 13, quiet window 3 (window 1 repeated): the node at 30 Hz and three 10 Hz cameras, old node code (c2a6529,
# main before this session) and this checkout interleaved; the GC pause. Run from the repository
# root:  /work/notes/quiet_window.sh benchmarks/results/quiet3/window3.sh
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet3; OLD=${OLD:-c2a6529}
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_node.py --mode processes --rates 30 --duration-s 60 --code $OLD worktree --out $R/node_30hz_processes_w3.json 2>&1 | grep -v '^{'; L; } > $R/w3_node_30hz.log 2>&1
{ L; python benchmarks/bench_node.py --mode processes --cameras 3 --rates 10 --num-threads 1 --duration-s 30 --code $OLD worktree --out $R/node_3cams_10hz_processes_w3.json 2>&1 | grep -v '^{'; L; } > $R/w3_3cams_10hz.log 2>&1
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 5 2>&1 | grep -v Warn; L; } > $R/w3_eval.log 2>&1
echo done
