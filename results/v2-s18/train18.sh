#!/bin/bash
# session 18: the DiT trained 60 more minutes on vae_v2g's latents, and beside it the VAE decoder
# alone (encoder and latent statistics frozen, so the DiT still fits); one thread each
cd /work/main
export PATH=/work/main/.venv/bin:$PATH
date
OMP_NUM_THREADS=1 ninb train ldm --data cache/bandai-v2 --vae runs/vae_v2g/best --init runs/ldm_v2j_g0.3/best --preset small --out runs/ldm_v2k --minutes ${MIN:-60} --threads 1 --batch 32 --lr 1e-4 --p-bernoulli 0.35 --max-startend-keys 8 --p-partial 0.25 --lambda-geo 0.3 --source-weights 1,4 --seed 6 --quiet > runs/ldm_v2k.out 2>&1 &
OMP_NUM_THREADS=1 ninb train vae --data cache/bandai-v2 --init runs/vae_v2g/best --decoder-only --preset small --out runs/vae_v2h_dec --minutes ${MIN:-60} --lr 1.5e-4 --crop 128 --w-vel 5 --w-acc 2 --source-weights 1,4 --seed 7 --threads 1 --batch 32 --quiet > runs/vae_v2h_dec.out 2>&1 &
wait
date
