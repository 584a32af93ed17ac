#!/usr/bin/env bash
# issue 13 measurements on a quiet machine (all engineers done, training finished)
source env.sh >/dev/null 2>&1 && export ROS_DOMAIN_ID=163 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
R=benchmarks/results/quiet2; mkdir -p $R
L() { echo "# $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)"; }
{ L; python benchmarks/bench_node.py --mode processes --rates 30 --duration-s 60 --out $R/node_30hz_processes.json 2>&1 | grep -v '^{'; L; } > $R/run1_node_30hz.log 2>&1
{ L; python benchmarks/bench_node.py --mode processes --cameras 3 --rates 10 --num-threads 1 --duration-s 30 --out $R/node_3cams_10hz_processes.json 2>&1 | grep -v '^{'; L; } > $R/run2_3cams_10hz.log 2>&1
{ L; python benchmarks/bench_eval.py --run /tmp/w13/s1_r5 --model models/default.pt --frames 200 --repeats 3 2>&1; L; } > $R/run3_eval.log 2>&1
{ L; python benchmarks/bench_node.py --mode inprocess --rates 30 --duration-s 60 --out $R/node_30hz_inprocess.json 2>&1 | grep -v '^{'; L; } > $R/run4_node_30hz_inprocess.log 2>&1
echo done
