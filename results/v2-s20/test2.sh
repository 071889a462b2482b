#!/bin/bash
cd /work/main
(results/v2-s20/mm64c.sh runs/c20/G2 G2c08 img test 0.8; results/v2-s20/evalc.sh runs/c20/G2 G2c08 test startend2 0.8 img) &
(for s in random5 late5; do results/v2-s20/evalc.sh runs/c20/G2 G2c08 test $s 0.8 img; done) &
wait
