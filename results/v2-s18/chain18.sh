#!/bin/bash
# after train18.sh: package the two candidates, validation reconstruction, then the validation protocol on both
cd /work/main
export PATH=/work/main/.venv/bin:$PATH
while pgrep -f "train18.sh" >/dev/null; do sleep 15; done
date
python -m ninb.train.package --vae runs/vae_v2g/best --dit runs/ldm_v2k/best --data cache/bandai-v2 --out runs/c18/K --guidance runs/c16/guidance_v3.json
python -m ninb.train.package --vae runs/vae_v2h_dec/best --dit runs/ldm_v2k/best --data cache/bandai-v2 --out runs/c18/KD --guidance runs/c16/guidance_v3.json
for n in K KD; do cp -r python/ninb/weights/bandai-small/evaluator runs/c18/$n/evaluator; done
date
{
echo "PYTHONPATH=python python benches/recon_by_dataset.py runs/vae_v2g/best runs/vae_v2h_dec/best --data cache/bandai-v2 --split val --threads 1 > runs/c18/recon_val.txt 2>&1; python -m ninb.train.check_vae --vae runs/vae_v2h_dec/best --data cache/bandai-v2 --split val --threads 1 > runs/c18/check_vae_val_v2h_dec.txt 2>&1"
for n in K KD; do
  for s in random5 startend2 late5; do echo "bash runs/c18/eval.sh $n val $s real img none"; done
  echo "bash runs/c18/mm64.sh runs/c18/$n $n img val"
done
} | xargs -P 2 -I{} bash -c "{}"
date
