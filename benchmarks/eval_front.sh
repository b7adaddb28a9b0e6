#!/usr/bin/env bash
# Calibrate, ship and measure front-camera weights: the procedural cross-area split, the held-out
# real-photo place, the uncertainty, the features and keypoints, the closed loop and the demo.
#   bash benchmarks/eval_front.sh CHECKPOINT [OUT_DIR]
# Needs data/sim_front (pureacl sim --config sim_default --out data/sim_front write.masks=true) and
# data/photo_front (pureacl sim --config sim_photo --out data/photo_front).
set -euo pipefail
CKPT=${1:?checkpoint}
OUT=${2:-runs/eval_front}
mkdir -p "$OUT"
P=.venv/bin
BASIN="model.optimizer.basin.enabled=true"
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}
# 1. the one calibration step (validation of the procedural towns and the photo places together)
$P/pureacl eval --dataset data/sim_front --layout kitti --split test2 --checkpoint "$CKPT" --study calibrate \
    --val-split val --save-calibrated "$OUT/calibrated.pt" --plot "$OUT/calibration.png" --json "$OUT/calibrate.json" $BASIN
# 2. accuracy tables with the calibrated weights (their conf has the basin search on)
$P/pureacl eval --dataset data/sim_front --layout kitti --split test2 --checkpoint "$OUT/calibrated.pt" \
    --json "$OUT/sim_test2.json"
$P/pureacl eval --dataset data/photo_front --layout kitti --split test2 --checkpoint "$OUT/calibrated.pt" \
    --json "$OUT/photo_test2.json"
# 3. features, keypoints, occluders
$P/python -m benchmarks.feature_quality "$OUT/calibrated.pt" data/sim_front --layout kitti --split test2 \
    --json "$OUT/features_sim.json"
$P/python -m benchmarks.feature_quality "$OUT/calibrated.pt" data/photo_front --layout kitti --split test2 \
    --json "$OUT/features_photo.json"
$P/python -m benchmarks.kitti_keypoints --checkpoint "$OUT/calibrated.pt" --json "$OUT/kitti_keypoints.json" \
    --plot "$OUT/kitti_keypoints.png"
# 4. the visual fix in the loop: a fresh 1.6 km drive (town seed 78), closed loop and the paper's protocol
#    pureacl sim --out data/sim_drift_fresh --rig front --seed 78 splits.train_towns=1 splits.test_towns=0 \
#        splits.drives_per_town=1 splits.frames_per_drive=2000 splits.val_frames=0 splits.same_area_frames=0 write.kitti=false
if [ -d data/sim_drift_fresh ]; then
  PUREACL_WEIGHTS_CKPT="$OUT/calibrated.pt"
  $P/pureacl drift --dataset data/sim_drift_fresh --visual model --weights "$PUREACL_WEIGHTS_CKPT" \
      --out "$OUT/drift_closed" --json "$OUT/drift_closed/drift.json" engine.odometry.corr_time=2
fi
