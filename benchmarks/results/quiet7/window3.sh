#!/usr/bin/env bash
# issue 13, seventh set, quiet window 3: the node at 30 Hz, 30 s runs, 7346026 (hand-off to the
# idle worker: the executor waits for the take) vs this checkout (the executor, alone on it,
# waits until the frame is processed), two rounds in alternating order; then the eval's model
# pass thread by thread (45567bc vs this checkout vs bare) and bench_eval. From the repository
# root:   /work/notes/quiet_window.sh benchmarks/results/quiet7/window3.sh
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet7
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
k=0
for codes in "7346026 worktree" "worktree 7346026"; do
  k=$((k + 1))
  { L; python benchmarks/bench_node.py --mode processes --rates 30 --duration-s 30 --code $codes --out $R/w3_node_30hz_30s_round$k.json 2>&1 | grep -v '^{'; L; } > $R/w3_node_round$k.log 2>&1
done
{ L; python benchmarks/bench_eval_threads.py --run /tmp/w13/s1_r5 --code 45567bc --repeats 4 2>&1 | grep -v Warn; L; } > $R/w3_threads.log 2>&1
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 3 2>&1 | grep -v Warn; L; } > $R/w3_eval.log 2>&1
echo done
