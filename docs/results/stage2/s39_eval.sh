source scripts/device_setup.sh > /dev/null || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage (device tool, carry .whl): bash docs/results/stage2/s39_eval.sh [T]
# The committed visual routes with the committed expert (pretrained/expert_track of commit 2b5850c), 1,000 MJX
# episodes each, six processes at once, each limited to T seconds (default 240): pretrained/visual_pose refined on the
# pixels (--refine-pixels --pose-std-deg 0.3 2) with evaluation seed 1, on its run's own settings with seed 0, and the
# pixel-fitting tracker (--tracker) with seed 1, each on the train and the real suite.
# Files: one archive, $OUT/s39_eval.tgz (runs/s39e/*.json / .log).
T=${1:-240}; R=runs/s39e; mkdir -p $R; S=$(date +%s); trap 'tar czf $OUT/s39_eval.tgz $R; ls -la $OUT' EXIT
for s in train real; do
  timeout $T python3 -m train.evaluate --checkpoint pretrained/visual_pose --refine-pixels --pose-std-deg 0.3 2 \
    --episodes 1000 --suite $s --seed 1 --batch 250 --json $R/vp_refine_${s}_s1.json > $R/vp_refine_${s}_s1.log 2>&1 &
  timeout $T python3 -m train.evaluate --checkpoint pretrained/visual_pose --episodes 1000 --suite $s --seed 0 \
    --batch 250 --json $R/vp_own_${s}_s0.json > $R/vp_own_${s}_s0.log 2>&1 &
  timeout $T python3 -m train.evaluate --checkpoint pretrained/expert_track --tracker --episodes 1000 --suite $s \
    --seed 1 --batch 500 --json $R/tr_${s}_s1.json > $R/tr_${s}_s1.log 2>&1 &
done; wait
for f in $R/*.log; do echo "$f"; grep -v -i -e warp -e ' episodes$' -e cuda_timer -e '^note' "$f" | head -1; done
echo "end at $(( $(date +%s) - S )) s"; nvidia-smi --query-gpu=name,memory.used --format=csv
