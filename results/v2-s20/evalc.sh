#!/bin/bash
# evalc.sh MODEL TAG SPLIT SETTING CFG METHODS... : standard protocol, paper rows, R=1, 16 mm conditions, one thread
cd /work/main
m=$1; tag=$2; sp=$3; s=$4; cfg=$5; shift 5
.venv/bin/ninb eval --protocol standard --model $m --data cache/bandai-v2 --split $sp --settings $s --cfg $cfg \
  --methods "$@" --variants paper --repeats 1 --mm-conditions 16 --threads 1 --quiet --out runs/c20/${tag}_${sp}_${s}.json > runs/c20/${tag}_${sp}_${s}.log 2>&1
python3 runs/summ.py runs/c20/${tag}_${sp}_${s}.results.json
