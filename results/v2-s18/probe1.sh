#!/bin/bash
cd /work/main
runs/c18/mm64.sh runs/c18/gf15 gf15 img
runs/c18/mm64.sh bandai-small ship_geo img-geo
runs/c18/mm64.sh runs/c18/fin5 fin5 img
