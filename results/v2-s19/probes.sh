#!/bin/bash
cd /work/main
while pgrep -f "c19/eval.s[h]" > /dev/null || pgrep -f "c19/mm64.s[h]" > /dev/null; do sleep 10; done
.venv/bin/ninb eval --protocol standard --model runs/c19/L --data cache/bandai-v2 --split val --settings startend2 \
  --methods img --variants paper --repeats 1 --windows 64 --mm-conditions 64 --cfg 1.0 --threads 1 --quiet \
  --out runs/c19/L_cfg1.0_val_se_mm64.json > runs/c19/L_cfg1.0_val_se_mm64.log 2>&1 &
runs/c19/mm64.sh runs/c19/L_g25 L_g25 img val &
wait
python3 runs/summ.py runs/c19/L_cfg1.0_val_se_mm64.results.json runs/c19/L_g25_val_se_mm64.results.json
