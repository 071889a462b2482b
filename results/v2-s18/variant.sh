#!/bin/bash
# variant.sh NAME KEY=VALUE... : a model folder under runs/c18/NAME sharing the shipped weights, with guidance keys overridden
cd /work/main
n=$1; shift
src=python/ninb/weights/bandai-small
rm -rf runs/c18/$n && mkdir -p runs/c18/$n
for d in vae dit evaluator condmdi tst; do ln -s $PWD/$src/$d runs/c18/$n/$d; done
python3 - "$src/model.json" "runs/c18/$n/model.json" "$@" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
for kv in sys.argv[3:]:
    k, v = kv.split("=", 1)
    m["guidance"][k] = json.loads(v)
json.dump(m, open(sys.argv[2], "w"), indent=1)
PY
