#!/usr/bin/env bash
# The whole flow on the embedded toy dataset: generate, look at what each δ retrieves, retrieve, train ACT.
set -euo pipefail
export HF_HUB_OFFLINE=1
DATA=${DATA:-data/generated}
lerobot-sbr make-dataset toy-reach --out "$DATA/toy_reach" --image-size 48 --force
lerobot-sbr retrieve --repo-id lerobot_sbr/toy_reach --root "$DATA/toy_reach" --expert-episodes 0-9 \
    --dry-run --delta 0.9 0.95 0.98 0.99
lerobot-sbr retrieve --repo-id lerobot_sbr/toy_reach --root "$DATA/toy_reach" --expert-episodes 0-9 \
    --delta 0.95 --output-root "$DATA/toy_reach_sbr" --force
lerobot-train --policy.type=act --dataset.repo_id=lerobot_sbr/toy_reach_sbr --dataset.root="$DATA/toy_reach_sbr" \
    --steps=200 --batch_size=8 --num_workers=0 --policy.device=cpu --policy.push_to_hub=false \
    --output_dir=outputs/train/toy_reach_act --save_freq=200
