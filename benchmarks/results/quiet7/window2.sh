#!/usr/bin/env bash
# issue 13, seventh set, quiet window 2: the eval's model pass thread by thread: 45567bc (this
# set's start: staged pipeline), 7346026 (each batch decoded + detected in one pool thread) and
# this checkout (+ JPEGs decoded straight onto the letterbox canvases) against bare; bench_eval's
# ratios; then the default node at 30 Hz, 60 s, three runs (hand-off to the idle worker). From
# the repository root:   /work/notes/quiet_window.sh benchmarks/results/quiet7/window2.sh
# /tmp/w13/s1_r5 = `synth --run-dir /tmp/w13/s1_r5 --scenarios 1 --runs 5 --start-s 4 --duration-s 20`
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet7
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_eval_threads.py --run /tmp/w13/s1_r5 --code 45567bc 7346026 --repeats 3 2>&1 | grep -v Warn; L; } > $R/w2_threads.log 2>&1
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 3 2>&1 | grep -v Warn; L; } > $R/w2_eval.log 2>&1
for k in 1 2 3; do
  { L; python benchmarks/bench_node.py --mode processes --rates 30 --duration-s 60 --out $R/w2_node_30hz_60s_run$k.json 2>&1 | grep -v '^{'; L; } > $R/w2_node_30hz_run$k.log 2>&1
done
echo done
