#!/bin/bash
# mm64c.sh MODEL TAG METHOD [SPLIT] [CFG]: Start/End spread on 64 conditions (64 windows), one thread
# (runs/summ.py is results/v2-s19/summ.py, copied)
cd /work/main
m=$1; tag=$2; me=$3; sp=${4:-val}; cfg=${5:-1.2}
.venv/bin/ninb eval --protocol standard --model $m --data cache/bandai-v2 --split $sp --settings startend2 \
  --methods $me --variants paper --repeats 1 --windows 64 --mm-conditions 64 --cfg $cfg --threads 1 --quiet \
  --out runs/c20/${tag}_${sp}_se_mm64.json > runs/c20/${tag}_${sp}_se_mm64.log 2>&1
python3 runs/summ.py runs/c20/${tag}_${sp}_se_mm64.results.json
