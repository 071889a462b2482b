#!/bin/bash
# The representation ablation's models, like for like: for each latent (the INR, an MLD-style transformer VAE,
# an MMM-style VQ-VAE) one VAE stage and one DiT stage of MINUTES each (the DiT's preset and recipe the same for
# all three), then the MMM baseline's masked transformer over the VQ-VAE's codes, shipped into the VQ model folder.
#   benches/train_representations.sh OUT [MINUTES] [DATA]      (default 48 minutes per stage, cache/bandai-v2)
# The three VAEs train side by side (one thread each), then the three DiTs and the MMM transformer, so every
# stage of a kind sees the same share of the machine;
# every stage resumes where it stopped (rerun the same command). Writes OUT/{inr,mld,vq}-{vae,ldm}, OUT/mmm and
# the model folders OUT/{inr,mld,vq}-ldm/model (the last with mmm/).
set -e
out=${1:?usage: benches/train_representations.sh OUT [MINUTES] [DATA]}; min=${2:-48}; data=${3:-cache/bandai-v2}
mkdir -p "$out"
vae() { ninb train vae --data "$data" --preset "$2" --out "$out/$1-vae" --minutes "$min" --lr 5e-4 --threads 1 \
  --quiet --resume > "$out/$1-vae.log" 2>&1; }
ldm() { ninb train ldm --data "$data" --vae "$out/$1-vae/best" --preset small --out "$out/$1-ldm" --minutes "$min" \
  --threads 1 --quiet --resume > "$out/$1-ldm.log" 2>&1; }
vae inr small & vae mld mld-small & vae vq vq-small & wait
ldm inr & ldm mld & ldm vq &
ninb train mmm --data "$data" --vq "$out/vq-vae/best" --out "$out/mmm" --minutes "$min" --threads 1 --quiet --resume \
  > "$out/mmm.log" 2>&1 &
wait
ninb package --mmm "$out/mmm/best" --out "$out/vq-ldm/model" --overwrite
