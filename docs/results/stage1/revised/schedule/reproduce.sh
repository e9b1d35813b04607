# The committed expert's recipe from random initialisation, its four phases one after another
# (pretrained/expert/README.md): QPG's `qpg` preset with the clearance weight 0, then 100, then 300 twice, each phase
# fine-tuning the previous one's networks with fresh optimisers, stopped at the iterations the committed run reached;
# the result is the last phase's `best` (the policy of its best periodic evaluation).
#   bash docs/results/stage1/revised/schedule/reproduce.sh [OUT] [SEED]
# On one GPU: about 10, 3, 7 and 3 minutes of training alone (the committed run shared its GPU with other arms); each
# phase resumes when the same command is run again. Then evaluates the result with MJX physics.
set -eu
OUT=${1:-runs/expert_qpg}; SEED=${2:-0}
python -m train.expert --preset qpg --seed "$SEED" --set env.w_clear=0 --stop-at 4890 --out "$OUT/phase1"
python -m train.expert --preset qpg --seed "$SEED" --set env.w_clear=100 --stop-at 1323 --init-from "$OUT/phase1" \
  --out "$OUT/phase2"
python -m train.expert --preset qpg --seed "$SEED" --set env.w_clear=300 --stop-at 3532 --init-from "$OUT/phase2" \
  --out "$OUT/phase3"
python -m train.expert --preset qpg --seed "$SEED" --set env.w_clear=300 --stop-at 1200 --init-from "$OUT/phase3" \
  --out "$OUT/phase4"
for suite in train real; do
  python -m train.evaluate --checkpoint "$OUT/phase4/best" --suite $suite --episodes 1000 --seed 0 \
    --json "$OUT/phase4/best/eval_mjx_$suite.json"
done
