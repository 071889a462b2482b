#!/bin/bash
cd /work/main
{
for s in random5 startend2 late5; do echo "bash runs/c18/eval.sh JD val $s real img none"; done
echo "bash runs/c18/mm64.sh runs/c18/JD JD img val"
} | xargs -P 2 -I{} bash -c "{}"
date
