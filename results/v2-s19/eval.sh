#!/bin/bash
# eval.sh MODEL TAG SPLIT SETTING METHODS... : standard protocol, paper rows, R=1, 16 mm conditions, one thread
cd /work/main
m=$1; tag=$2; sp=$3; s=$4; shift 4
.venv/bin/ninb eval --protocol standard --model $m --data cache/bandai-v2 --split $sp --settings $s \
  --methods "$@" --variants paper --repeats 1 --mm-conditions 16 --threads 1 --quiet --out runs/c19/${tag}_${sp}_${s}.json > runs/c19/${tag}_${sp}_${s}.log 2>&1
python3 runs/summ.py runs/c19/${tag}_${sp}_${s}.results.json
