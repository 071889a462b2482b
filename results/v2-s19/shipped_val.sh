#!/bin/bash
cd /work/main
W=python/ninb/weights/bandai-small
runs/c19/mm64.sh $W shipped img val
for s in startend2 random5 late5; do runs/c19/eval.sh $W shipped val $s real img none; done
