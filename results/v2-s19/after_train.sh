#!/bin/bash
# after the DiT run: package the candidate, time the pipeline on the idle machine, then validation in two chains
cd /work/main
while pgrep -f "ldm_v2l_si[g]" > /dev/null || pgrep -f "refine_val.s[h]" > /dev/null; do sleep 10; done
W=python/ninb/weights/bandai-small
.venv/bin/python -m ninb.train.package --vae $W/vae --dit runs/ldm_v2l_sig/best --data cache/bandai-v2 --out runs/c19/L --guidance runs/c19/guidance.json > runs/c19/package_L.log 2>&1
cp -r $W/evaluator $W/condmdi $W/tst runs/c19/L/
uptime > runs/c19/bench.log
PYTHONPATH=python .venv/bin/python benches/bench_pipeline.py --json runs/c19/bench_v2_a.json >> runs/c19/bench.log 2>&1
PYTHONPATH=python .venv/bin/python benches/bench_pipeline.py --model /work/v1/python/ninb/weights/bandai-small --json runs/c19/bench_v1.json >> runs/c19/bench.log 2>&1
PYTHONPATH=python .venv/bin/python benches/bench_pipeline.py --json runs/c19/bench_v2_b.json >> runs/c19/bench.log 2>&1
uptime >> runs/c19/bench.log
(runs/c19/mm64.sh runs/c19/L L img val; runs/c19/eval.sh runs/c19/L L val startend2 real img none) > runs/c19/L_chain1.out 2>&1 &
(runs/c19/eval.sh runs/c19/L L val random5 real img none; runs/c19/eval.sh runs/c19/L L val late5 real img none) > runs/c19/L_chain2.out 2>&1 &
wait
