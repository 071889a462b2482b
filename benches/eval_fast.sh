#!/bin/bash
# The default sampler against steps=100 IMG through the standard protocol on the validation split,
# paired (same windows, keys and seeds), then benches/eval_fast.py's comparison:
#   benches/eval_fast.sh OUT [WINDOWS] [DATA]      (default 192 windows of cache/bandai-v2)
# writes OUT/ref/<setting>.json (steps=100), OUT/fast/<setting>.json (the model's default steps) and
# OUT/eval_fast.json. Each run resumes where it stopped; ~3.5 CPU-hours at 192 windows, almost all of
# it the steps=100 runs. Never the test split.
set -e
out=${1:?usage: benches/eval_fast.sh OUT [WINDOWS] [DATA]}; n=${2:-192}; data=${3:-cache/bandai-v2}
fast=$(python -c "import ninb; print(ninb.InBetweener.from_pretrained('bandai-small').default_steps)")
for s in random5 startend2 late5; do
  for run in "ref 100" "fast $fast"; do
    set -- $run
    mkdir -p "$out/$1"
    ninb eval --protocol standard --split val --data "$data" --settings $s --methods real img --variants paper \
      --windows "$n" --repeats 1 --steps $2 --threads 1 --out "$out/$1/$s.json" --quiet
  done
done
python "$(dirname "$0")/eval_fast.py" "$out/ref" "$out/fast" --json "$out/eval_fast.json"
