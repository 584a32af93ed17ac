#!/usr/bin/env bash
# issue 13, seventh set, quiet window 4 (main's final code of this set): the default node at
# 30 Hz for 60 s as a `detector` process, three runs (hand-off to the idle worker); the eval's
# model pass thread by thread, 45567bc (this set's start) vs this checkout vs bare, 5 rounds;
# bench_eval. From the repository root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet7/window4.sh
# /tmp/w13/s1_r5 = `synth --run-dir /tmp/w13/s1_r5 --scenarios 1 --runs 5 --start-s 4 --duration-s 20`
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet7
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
for k in 1 2 3; do
  { L; python benchmarks/bench_node.py --mode processes --rates 30 --duration-s 60 --out $R/w4_node_30hz_60s_run$k.json 2>&1 | grep -v '^{'; L; } > $R/w4_node_30hz_run$k.log 2>&1
done
{ L; python benchmarks/bench_eval_threads.py --run /tmp/w13/s1_r5 --code 45567bc --repeats 5 2>&1 | grep -v Warn; L; } > $R/w4_threads.log 2>&1
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 3 2>&1 | grep -v Warn; L; } > $R/w4_eval.log 2>&1
echo done
