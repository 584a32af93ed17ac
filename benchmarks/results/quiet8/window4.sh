#!/usr/bin/env bash
# issue 13, eighth set, quiet window 4 (this checkout: main 82e9a7a + a 1 ms thread switch
# interval during the eval's model pass): the eval's model pass, this checkout vs 82e9a7a vs
# bare, each a fresh interpreter, 4 rounds; bench_eval (one long-lived process, 3 rounds); the
# default node at 30 Hz, main at the start of the set (74d8a08) vs this checkout, interleaved,
# 30 s, two rounds in alternating order. foreign_cpu.py logs any process of another worktree
# that runs meanwhile. From the root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet8/window4.sh
# /tmp/w13/s1_r5 = `synth --run-dir /tmp/w13/s1_r5 --scenarios 1 --runs 5 --start-s 4 --duration-s 20`
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet8
python $R/foreign_cpu.py > $R/w4_foreign.log 2>&1 & FOREIGN=$!; trap 'kill $FOREIGN' EXIT
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_eval_threads.py --run /tmp/w13/s1_r5 --code 82e9a7a --repeats 4 2>&1 | grep -v Warn; L; } > $R/w4_threads.log 2>&1
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 3 2>&1 | grep -v Warn; L; } > $R/w4_eval.log 2>&1
for k in 1 2; do
  code="74d8a08 worktree"; [[ $k == 2 ]] && code="worktree 74d8a08"
  { L; python benchmarks/bench_node.py --mode processes --rates 30 --duration-s 30 --code $code --out $R/w4_node_30hz_30s_round$k.json 2>&1 | grep -v '^{'; L; } > $R/w4_node_round$k.log 2>&1
done
echo done
