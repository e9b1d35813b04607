source scripts/device_setup.sh > /dev/null || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage (device tool, carry .whl): bash docs/results/stage1/s39_job.sh [SEEDN [GROW [UPDATES [BATCH [LR [TF [TE [TV [SEED]]]]]]]]]
# A plan library without a planner: pretrained/expert_track flies SEEDN new starts (default 16,384) and its successful
# flights become plans (train.bc --track-seed-policy), GROW more plans (default 8,192 starts) are grown from them, the
# plans at |roll| >= 60 deg count twice; then pretrained/expert_track (its 3 x 512 layers, its normaliser) is fitted
# further to two DART flights of every LQR teacher: UPDATES updates (default 60,000) of BATCH steps (default 8,192) at
# LR (default 2e-4, cosine to 5 %), all limited to TF seconds (default 300). Then the fit over 1,000 MJX episodes of
# the train and the real suite, evaluation seeds 0 and 1, four processes at once, limited to TE seconds (default 90);
# then, limited to TV seconds (default 170; 0: skipped), the visual routes with the fit as their expert, seed 0: the
# pixel-fitting tracker (--tracker) and pretrained/visual_pose (its readout unchanged, the teacher in a copy of its
# config set to the fit) with --refine-pixels --pose-std-deg 0.3 2, batch 250. SEED: train.bc --seed (default 39; it
# draws the new starts).
# Everything lands in runs/s39 there and comes back as one file, $OUT/s39.tgz (the device tool returns 8 files at most).
SN=${1:-16384}; G=${2:-8192}; U=${3:-60000}; B=${4:-8192}; LR=${5:-2e-4}; TF=${6:-300}; TE=${7:-90}; TV=${8:-170}; SD=${9:-39}
S=$(date +%s); R=runs/s39; mkdir -p $R; trap 'tar czf $OUT/s39.tgz $R; ls -la $OUT' EXIT
timeout $TF python3 -m train.bc --init-from pretrained/expert_track --keep-normaliser --track --physics jax \
  --track-seed-policy pretrained/expert_track $SN --track-grow $G --track-oversample 60 2 --track-rollouts 2 \
  --track-rounds 0 --chunk 4096 --updates $U --batch-size $B --lr $LR --seed $SD --out $R/fit 2>&1 \
  | grep --line-buffered -v -i warp > $R/fit.log
grep -v "  update " $R/fit.log; echo "fit done at $(( $(date +%s) - S )) s"
rm -rf $R/fit/round0   # the same weights as $R/fit (one round)
[ -f $R/fit/policy.msgpack ] || exit 1
for s in train real; do for e in 0 1; do
  timeout $TE python3 -m train.evaluate --checkpoint $R/fit --episodes 1000 --suite $s --seed $e \
    --json $R/ev_${s}_s$e.json > $R/ev_${s}_s$e.log 2>&1 &
done; done; wait
for f in $R/ev_*.log; do echo "$f"; grep -v -i -e warp -e ' episodes$' "$f" | head -1; done
echo "expert evaluated at $(( $(date +%s) - S )) s"; [ "$TV" -gt 0 ] || exit 0
cp -r pretrained/visual_pose $R/vp && rm -f $R/vp/eval_*.json
python3 -c "import json; p='$R/vp/config.json'; c=json.load(open(p)); c['readout']['teacher']='$R/fit'; json.dump(c, open(p, 'w'), indent=2)"
for s in train real; do
  timeout $TV python3 -m train.evaluate --checkpoint $R/fit --tracker --episodes 1000 --suite $s --batch 500 \
    --json $R/tr_$s.json > $R/tr_$s.log 2>&1 &
  timeout $TV python3 -m train.evaluate --checkpoint $R/vp --refine-pixels --pose-std-deg 0.3 2 --episodes 1000 \
    --suite $s --batch 250 --json $R/vp_$s.json > $R/vp_$s.log 2>&1 &
done; wait
for f in $R/tr_*.log $R/vp_*.log; do echo "$f"; grep -v -i -e warp -e ' episodes$' "$f" | head -1; done
echo "end at $(( $(date +%s) - S )) s"; nvidia-smi --query-gpu=name,memory.used --format=csv
