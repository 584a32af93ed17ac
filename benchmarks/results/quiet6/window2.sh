#!/usr/bin/env bash
# issue 13, sixth set, quiet window 2 (the final code of this set): tracker CPU vs the set's
# start (b4794d0), the eval vs bare, then the default node at 30 Hz for 60 s as a `detector`
# process, three runs (bare blocks of 90 + 90 frames). From the repository root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet6/window2.sh
# /tmp/w13/s1_r5 = `synth --run-dir /tmp/w13/s1_r5 --scenarios 1 --runs 5 --start-s 4 --duration-s 20`
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet6
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_tracker_cost.py --code ${BEFORE:-b4794d0} --repeats 3 --inner 2 /tmp/w13/s1_r5 bags/sample bags/turns 2>&1 | grep -v Warn; L; } > $R/w2_tracker.log 2>&1
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 5 2>&1 | grep -v Warn; L; } > $R/w2_eval.log 2>&1
for k in 1 2 3; do
  { L; python benchmarks/bench_node.py --mode processes --rates 30 --duration-s 60 --out $R/node_30hz_60s_run$k.json 2>&1 | grep -v '^{'; L; } > $R/w2_node_30hz_run$k.log 2>&1
done
echo done
