#!/bin/bash
# mm64d.sh MODEL TAG METHOD [SPLIT] (no --cfg: each method at the model card's scale): Start/End spread on 64 conditions (64 windows), one thread
cd /work/main
m=$1; tag=$2; me=$3; sp=${4:-val}; 
.venv/bin/ninb eval --protocol standard --model $m --data cache/bandai-v2 --split $sp --settings startend2 \
  --methods $me --variants paper --repeats 1 --windows 64 --mm-conditions 64 --threads 1 --quiet \
  --out runs/c20/${tag}_${sp}_se_mm64.json > runs/c20/${tag}_${sp}_se_mm64.log 2>&1
python3 runs/summ.py runs/c20/${tag}_${sp}_se_mm64.results.json
