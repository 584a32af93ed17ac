#!/usr/bin/env bash
# issue 13, eighth set, quiet window 3 (a162f3d: tracking in the detection threads): the eval's
# model pass thread by thread, this checkout vs 9da5308 (tracking in the calling thread, the
# same warm-up) vs bare, each a fresh interpreter, 4 rounds; bench_eval (one long-lived
# process, 3 rounds); the probe's own dispatch with no detector (20 s); the default node at
# 30 Hz for 60 s as a `detector` process, three runs (bench_node's bare segments).
# foreign_cpu.py logs any process of another worktree that runs meanwhile. From the root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet8/window3.sh
# /tmp/w13/s1_r5 = `synth --run-dir /tmp/w13/s1_r5 --scenarios 1 --runs 5 --start-s 4 --duration-s 20`
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet8
python $R/foreign_cpu.py > $R/w3_foreign.log 2>&1 & FOREIGN=$!; trap 'kill $FOREIGN' EXIT
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_eval_threads.py --run /tmp/w13/s1_r5 --code 9da5308 --repeats 4 2>&1 | grep -v Warn; L; } > $R/w3_threads.log 2>&1
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 3 2>&1 | grep -v Warn; L; } > $R/w3_eval.log 2>&1
{ L; python $R/probe_dispatch.py --seconds 15 2>&1 | grep -v Warn; L; } > $R/w3_probe_dispatch.log 2>&1
for k in 1 2 3; do
  { L; python benchmarks/bench_node.py --mode processes --rates 30 --duration-s 60 --out $R/w3_node_30hz_60s_run$k.json 2>&1 | grep -v '^{'; L; } > $R/w3_node_30hz_run$k.log 2>&1
done
echo done
