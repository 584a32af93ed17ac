#!/usr/bin/env bash
# issue 13, eighth set, quiet window 1 (b744114: warm-up in every detection thread at once,
# twice; network inputs from a free list): process_history.py sequences, each a fresh
# interpreter (does a process's history make bare / the eval cheaper?); bench_eval (one
# process) and bench_eval_threads (fresh processes, this checkout vs main at the start of the
# set); the default node at 30 Hz, SingleThreadedExecutor vs EventsExecutor (both with the
# hand-off), 30 s, two rounds in alternating order. foreign_cpu.py logs any process of another
# worktree that runs meanwhile (started after the pause). From the repository root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet8/window1.sh
# /tmp/w13/s1_r5 = `synth --run-dir /tmp/w13/s1_r5 --scenarios 1 --runs 5 --start-s 4 --duration-s 20`
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet8
python $R/foreign_cpu.py > $R/w1_foreign.log 2>&1 & FOREIGN=$!; trap 'kill $FOREIGN' EXIT
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; for s in bbbd ebeb Bbbd bbbd ebeb; do
    python $R/process_history.py $s 2>&1 | grep -v Warn; done; L; } > $R/w1_history.log 2>&1
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 2 2>&1 | grep -v Warn; L; } > $R/w1_eval.log 2>&1
{ L; python benchmarks/bench_eval_threads.py --run /tmp/w13/s1_r5 --code 74d8a08 --repeats 3 2>&1 | grep -v Warn; L; } > $R/w1_threads.log 2>&1
for k in 1 2; do
  ex="default events"; [[ $k == 2 ]] && ex="events default"
  { L; python benchmarks/bench_node.py --mode processes --rates 30 --duration-s 30 --executors $ex --out $R/w1_node_30hz_30s_round$k.json 2>&1 | grep -v '^{'; L; } > $R/w1_node_round$k.log 2>&1
done
echo done
