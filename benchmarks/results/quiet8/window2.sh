#!/usr/bin/env bash
# issue 13, eighth set, quiet window 2 (this checkout: warm-up in every detection thread at
# once, twice; network inputs from a free list; bench_node's bare segments through the run):
# the default node at 30 Hz for 60 s as a `detector` process, three runs; bench_eval (all
# variants in one long-lived process, 4 rounds) and bench_eval_threads (each variant a fresh
# interpreter, this checkout vs 74d8a08 = main at the start of the set, 3 rounds).
# foreign_cpu.py logs any process of another worktree that runs meanwhile. From the root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet8/window2.sh
# /tmp/w13/s1_r5 = `synth --run-dir /tmp/w13/s1_r5 --scenarios 1 --runs 5 --start-s 4 --duration-s 20`
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet8
python $R/foreign_cpu.py > $R/w2_foreign.log 2>&1 & FOREIGN=$!; trap 'kill $FOREIGN' EXIT
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 4 2>&1 | grep -v Warn; L; } > $R/w2_eval.log 2>&1
{ L; python benchmarks/bench_eval_threads.py --run /tmp/w13/s1_r5 --code 74d8a08 --repeats 3 2>&1 | grep -v Warn; L; } > $R/w2_threads.log 2>&1
for k in 1 2 3; do
  { L; python benchmarks/bench_node.py --mode processes --rates 30 --duration-s 60 --out $R/w2_node_30hz_60s_run$k.json 2>&1 | grep -v '^{'; L; } > $R/w2_node_30hz_run$k.log 2>&1
done
echo done
