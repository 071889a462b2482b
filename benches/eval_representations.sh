#!/bin/bash
# The representation ablation through the standard protocol on the validation split: the models of
# benches/train_representations.sh OUT, every row on the same windows, keys and seeds, scored by the shipped
# evaluator, `paper` rows (no refinement) at 100 steps; then the table and each VAE's reconstruction error.
#   benches/eval_representations.sh OUT [WINDOWS] [DATA]        (default 128 windows of cache/bandai-v2)
# writes OUT/eval/<latent>/<setting>.json, OUT/eval/table.json and OUT/eval/recon.json (JOBS evaluations at a time,
# default 2). Never the test split.
set -e
out=${1:?usage: benches/eval_representations.sh OUT [WINDOWS] [DATA]}; n=${2:-128}; data=${3:-cache/bandai-v2}
here=$(dirname "$0"); ev="$here/../python/ninb/weights/bandai-small/evaluator"
run="ninb eval --protocol standard --split val --data $data --evaluator $ev --repeats 1 --threads 1 --quiet \
  --variants paper --windows $n --steps 100 --mm-conditions 16"
jobs=${JOBS:-2}  # evaluations side by side, one thread each
for s in random5 startend8; do
  for a in inr mld vq; do
    echo "--model $out/$a-ldm/model --settings $s --methods real none img --out $out/eval/$a/$s.json"
  done
  echo "--model $out/vq-ldm/model --settings $s --methods real mmm --out $out/eval/mmm/$s.json"
done | xargs -P "$jobs" -L 1 $run
e="$out/eval"
python "$here/eval_representations.py" "INR w. IMG=$e/inr:img" "INR=$e/inr:none" "MLD-VAE w. IMG=$e/mld:img" \
  "MLD-VAE=$e/mld:none" "VQ-VAE w. IMG=$e/vq:img" "VQ-VAE=$e/vq:none" "MMM-style=$e/mmm:mmm" \
  --json "$e/table.json" --markdown
python "$here/recon_by_dataset.py" "$out/inr-vae/best" "$out/mld-vae/best" "$out/vq-vae/best" --data "$data" \
  --split val --json "$e/recon.json"
