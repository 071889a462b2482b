#!/bin/bash
# The default call's keyframe refinement count against its keys and its time: for each F, a copy of the model
# folder whose card's `sampler.guidance.final_inner_steps` is F (F - inner_steps refinement steps), its
# `default` rows (the user's call) on the validation split against the user's steps=100 call on the same
# windows, keys and seeds, and its speed beside steps=100 in one run (benches/bench_fast.py).
#   benches/refine_sweep.sh OUT [WINDOWS] [DATA] [MODEL] [F ...]     (default 128 windows; F = 13 24 30 40)
# writes OUT/ref100/<setting>.json, OUT/f<F>/<setting>.json, OUT/f<F>/keys_<setting>.json, OUT/f<F>/bench.json.
set -e
out=${1:?usage: benches/refine_sweep.sh OUT [WINDOWS] [DATA] [MODEL] [F ...]}; n=${2:-128}; data=${3:-cache/bandai-v2}
model=${4:-bandai-small}; shift $(( $# < 4 ? $# : 4 )); counts=${*:-13 24 30 40}
here=$(dirname "$0")
src=$(python -c "from ninb.models.hub import resolve_model_dir; print(resolve_model_dir('$model'))")
run="ninb eval --protocol standard --split val --data $data --repeats 1 --threads 1 --quiet --methods real img \
  --variants default --windows $n --mm-conditions 16"
for s in random5 startend2 late5; do
  $run --model "$model" --steps 100 --settings $s --out "$out/ref100/$s.json"
done
for f in $counts; do
  m="$out/f$f/model"
  [ -d "$m" ] || { mkdir -p "$out/f$f"; cp -r "$src" "$m"; python - "$m/model.json" "$f" <<'PY'
import json, sys
card = json.load(open(sys.argv[1])); card["sampler"].setdefault("guidance", {})["final_inner_steps"] = int(sys.argv[2])
json.dump(card, open(sys.argv[1], "w"), indent=1)
PY
  }
  for s in random5 startend2 late5; do
    $run --model "$m" --settings $s --out "$out/f$f/$s.json"
    python "$here/keys_ci.py" "$out/ref100/$s.json.d" "$out/f$f/$s.json.d" --setting $s --variant default \
      --json "$out/f$f/keys_$s.json" > /dev/null
  done
  python "$here/bench_fast.py" --model "$m" --data "$data" --rounds 3 --json "$out/f$f/bench.json" > /dev/null
done
