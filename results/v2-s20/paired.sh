#!/bin/bash
# paired.sh: shipped (seventeenth-session guidance, CFG 1.2) against the new default (geo_scale 0.2, IMG at CFG 0.8),
# the same windows, masks and seeds on this host; keys, spread and FID/KID differences with 95 % intervals
cd /work/main
py="env PYTHONPATH=python .venv/bin/python"
for sp in val test; do for s in random5 startend2 late5; do
  a=runs/c19/shipped_${sp}_$s.json.d; [ -d $a ] || a=runs/c20/shipped_${sp}_$s.json.d
  b=runs/c20/G2c08_${sp}_$s.json.d
  echo "== $sp $s ($a vs $b)"
  $py benches/keys_ci.py $a $b --setting $s | python3 -c "import json,sys; print('keys', json.load(sys.stdin)['difference'])"
  $py benches/spread_ci.py $a $b --setting $s | python3 -c "import json,sys; print('spread16', json.load(sys.stdin)['difference'])"
  $py -m ninb.eval.paired $a $b --evaluator python/ninb/weights/bandai-small/evaluator --setting $s --draws 200 | python3 -c "
import json,sys; d=json.load(sys.stdin); print('fid/kid', {k: round(v,2) for k,v in d.items() if isinstance(v,(int,float))})"
done
echo "== $sp startend2, 64 conditions"
$py benches/spread_ci.py runs/c19/shipped_${sp}_se_mm64.json.d runs/c20/G2c08_${sp}_se_mm64.json.d --setting startend2 | python3 -c "import json,sys; d=json.load(sys.stdin); print('spread64', d['difference'])"
$py benches/keys_ci.py runs/c19/shipped_${sp}_se_mm64.json.d runs/c20/G2c08_${sp}_se_mm64.json.d --setting startend2 | python3 -c "import json,sys; print('keys64', json.load(sys.stdin)['difference'])"
done
