#!/bin/bash
cd /work/main
results/v2-s20/mm64c.sh runs/c20/G25 G25c08 img val 0.8 &
results/v2-s20/mm64c.sh runs/c20/G2 G2c08 img val 0.8 &
wait
results/v2-s20/mm64c.sh runs/c20/G2 G2c10 img val 1.0 &
results/v2-s20/mm64c.sh runs/c20/G25 G25c09 img val 0.9 &
wait
