#!/bin/bash
# eval.sh NAME SPLIT SETTING METHODS... : the standard protocol on a candidate model folder runs/c18/NAME, one thread
cd /work/main
n=$1; sp=$2; s=$3; shift 3
.venv/bin/ninb eval --protocol standard --model runs/c18/$n --data cache/bandai-v2 --split $sp --settings $s \
  --methods "$@" --variants paper --repeats 1 --mm-conditions 16 --threads 1 --quiet --out runs/c18/${n}_${sp}_${s}.json > runs/c18/${n}_${sp}_${s}.log 2>&1
