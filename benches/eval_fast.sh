#!/bin/bash
# A model's default sampler against steps=100 IMG through the standard protocol on the validation split,
# paired (same windows, keys and seeds), then the comparisons EVAL.md and docs/sampling.md cite:
#   benches/eval_fast.sh OUT [WINDOWS] [DATA] [MODEL]     (default 128 windows of cache/bandai-v2, bandai-small)
# writes OUT/ref/<setting>.json (steps=100, `paper` rows: no refinement), OUT/fast/<setting>.json (the model's
# default steps: `paper` rows, and `default` rows, the user's call with its refinement),
# OUT/spread64-{ref,fast}.json (Start/End on 64 conditions of 4 samples), OUT/eval_fast.json and OUT/spread64.json.
# Each run resumes where it stopped; about 25 CPU-minutes at 128 windows. Never the test split.
set -e
out=${1:?usage: benches/eval_fast.sh OUT [WINDOWS] [DATA] [MODEL]}; n=${2:-128}; data=${3:-cache/bandai-v2}
model=${4:-bandai-small}
here=$(dirname "$0")
fast=$(python -c "import ninb; print(ninb.InBetweener.from_pretrained('$model').default_steps)")
run="ninb eval --protocol standard --split val --data $data --model $model --repeats 1 --threads 1 --quiet"
mkdir -p "$out/ref" "$out/fast"
for s in random5 startend2 late5; do
  $run --settings $s --methods real img --variants paper --windows "$n" --mm-conditions 16 --steps 100 \
    --out "$out/ref/$s.json"
  $run --settings $s --methods real img --variants paper default --windows "$n" --mm-conditions 16 --steps "$fast" \
    --out "$out/fast/$s.json"
done
python "$here/eval_fast.py" "$out/ref" "$out/fast" --json "$out/eval_fast.json"
for r in "ref 100" "fast $fast"; do
  set -- $r
  $run --settings startend2 --methods img --variants paper --windows 64 --mm-conditions 64 --steps $2 \
    --out "$out/spread64-$1.json"
done
python "$here/spread_ci.py" "$out/spread64-ref.json.d" "$out/spread64-fast.json.d" --setting startend2 \
  --json "$out/spread64.json"
