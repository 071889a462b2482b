#!/bin/bash
cd /work/main
(for s in startend2 random5 late5; do results/v2-s20/evalc.sh runs/c20/G2 G2c08 val $s 0.8 img none; done) &
(for s in startend2 random5 late5; do results/v2-s20/evalc.sh runs/c20/G2 G2c07 val $s 0.7 img; done) &
wait
