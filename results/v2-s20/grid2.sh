#!/bin/bash
cd /work/main
results/v2-s20/mm64c.sh runs/c20/G15 G15c08 img val 0.8 &
results/v2-s20/mm64c.sh runs/c20/G2 G2c07 img val 0.7 &
wait
