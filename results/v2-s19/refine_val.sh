#!/bin/bash
cd /work/main
while pgrep -f "c19/shipped_val.s[h]" > /dev/null; do sleep 10; done
W=python/ninb/weights/bandai-small
for s in random5 startend2 late5; do
.venv/bin/ninb eval --protocol standard --model $W --data cache/bandai-v2 --split val --settings $s \
  --methods img --variants paper refine --repeats 1 --mm-conditions 16 --threads 1 --quiet --out runs/c19/shippedR_val_$s.json > runs/c19/shippedR_val_$s.log 2>&1
python3 runs/summ.py runs/c19/shippedR_val_$s.results.json
done
