#!/bin/bash
# mm64c.sh MODEL TAG CFG [SPLIT] : Start/End spread on 64 conditions at a CFG scale, IMG, one thread
cd /work/main
m=$1; tag=$2; c=$3; sp=${4:-val}
.venv/bin/ninb eval --protocol standard --model $m --data cache/bandai-v2 --split $sp --settings startend2 \
  --methods img --variants paper --repeats 1 --windows 64 --mm-conditions 64 --cfg $c --threads 1 --quiet \
  --out runs/c18/${tag}_${sp}_se_mm64.json > runs/c18/${tag}_${sp}_se_mm64.log 2>&1
python3 runs/summ.py runs/c18/${tag}_${sp}_se_mm64.results.json
