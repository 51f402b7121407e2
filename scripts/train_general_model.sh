#!/usr/bin/env bash
# The general checkpoint models/fe_fusion_general.pt, made by the package's own commands:
# simulate the daytime, sunset and night drives of worlds 7, 1, 2 and 3 (one training area
# each) and of world 5 (the held-out validation world that picks the best epoch), then
# train NetVLAD and DRW-Net on the four areas (`fe-fusion-vpr train`, one --train per world).
# Usage: scripts/train_general_model.sh [WORK_DIR [TRAIN_SECONDS [SEED]]]  (defaults: general_model, 480, 0)
# Bags already in WORK_DIR/bags are reused. 2-core CPU: about 25 min; the result is
# WORK_DIR/training/model.pt (copy it to models/fe_fusion_general.pt to ship it).
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
set -euo pipefail
work=$(realpath -m "${1:-general_model}")
seconds=${2:-480}
seed=${3:-0}  # the weight seed (the shipped checkpoint: 0) and the training seed
cd "$ROOT"
drives() {  # the daytime, sunset and night bags of world $1
  for drive in daytime_t1 sunset_t2 night_t3; do echo "$work/bags/world$1/world$1_$drive"; done
}
for world in 7 1 2 3 5; do
  if [[ ! -e "$work/bags/world$world/world${world}_night_t3" ]]; then
    fe-fusion-vpr simulate --out "$work/bags/world$world" --seed "$world" --conditions daytime,sunset,night \
      --traverse-seeds 1,2,3 --route-length 240 --overwrite
  fi
done
areas=()
for world in 7 1 2 3; do areas+=(--train $(drives "$world")); done
# The demo's settings (fe_fusion_vpr_ros.demo.training_config): one place per 4 m, positives
# within 10 m, negatives beyond 25 m, Adam 1e-3 on the head, no PCA (32768-d descriptors).
fe-fusion-vpr train "${areas[@]}" --validate $(drives 5) --out "$work/training" \
  --position-topic /ground_truth/pose --spacing-m 4 \
  --set trainable=aggregation --set epochs=50 --set patience=50 --set seed="$seed" \
  --set positive_radius_m=10 --set negative_radius_m=25 --set recall_radius_m=10 \
  --set candidate_negatives=200 --set negatives_per_query=10 --set queries_per_step=4 \
  --set pca_dim=0 --set time_budget_s="$seconds"
