#!/usr/bin/env bash
# issue 13, eighth set, quiet window 5 (this checkout: branch issue13-swi = main cab489f + a 1 ms
# thread switch interval during the eval's model pass): the decision window for that branch.
# 1. bench_eval_threads: bare vs eval of this checkout vs eval of main (cab489f), each a fresh
#    interpreter, 4 interleaved rounds;
# 2. bench_eval (one long-lived process: bare vs eval model pass, 2 rounds each call), this
#    checkout and main (cab489f: `git archive` of the packages first on PYTHONPATH, in
#    benchmarks/.w5_main, prepared before the window), 2 calls each in alternating order.
# foreign_cpu.py logs any process of another worktree that runs meanwhile. From the root:
#   /work/notes/quiet_window.sh benchmarks/results/quiet8/window5.sh
# /tmp/w13/s1_r5 = `synth --run-dir /tmp/w13/s1_r5 --scenarios 1 --runs 5 --start-s 4 --duration-s 20`
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet8 D=benchmarks/.w5_main MAIN=cab489f
[[ $(cat $D/REF) == "$MAIN" ]] || { echo "$D is not $MAIN"; exit 1; }
MAINPATH=$D/ros2_ws/src/roadside_perception:$D/ros2_ws/src/roadside_msgs_py:$PYTHONPATH
python $R/foreign_cpu.py > $R/w5_foreign.log 2>&1 & FOREIGN=$!; trap 'kill $FOREIGN' EXIT
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_eval_threads.py --run /tmp/w13/s1_r5 --code $MAIN --repeats 4 2>&1 | grep -v Warn; L; } > $R/w5_threads.log 2>&1
EV="benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 2"
for k in 1 2; do
  order="branch main"; [[ $k == 2 ]] && order="main branch"
  for v in $order; do
    { L; echo "# bench_eval, $v (call $k)"
      if [[ $v == main ]]; then
        PYTHONPATH=$MAINPATH python -c "import roadside_perception.evaluation.offline as o; print('# offline.py:', o.__file__, 'SWITCH_INTERVAL_S' in vars(o))"
        PYTHONPATH=$MAINPATH python $EV 2>&1 | grep -v Warn
      else
        python -c "import roadside_perception.evaluation.offline as o; print('# offline.py:', o.__file__, 'SWITCH_INTERVAL_S' in vars(o))"
        python $EV 2>&1 | grep -v Warn
      fi; L; } > $R/w5_eval_${v}_call$k.log 2>&1
  done
done
echo done
