#!/bin/bash
cd /work/main
while pgrep -f "probe1.sh" >/dev/null; do sleep 10; done
runs/c18/mm64.sh runs/c18/gf50 gf50 img
