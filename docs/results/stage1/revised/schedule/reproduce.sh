# The committed expert's recipe from random initialisation (pretrained/expert/README.md), one command: QPG's `qpg`
# preset in four phases of clearance weight 0, 100, 300 and 300, each fine-tuning the previous one's networks with
# fresh optimisers, stopped at the iterations the committed run reached; the result (OUT) is the last phase's best
# periodic evaluation. Then evaluates it with MJX physics.
#   bash docs/results/stage1/revised/schedule/reproduce.sh [OUT] [SEED]
# On one GPU: about 10, 3, 7 and 3 minutes of training alone (the committed run shared its GPU with other arms); the
# same command resumes (add --max-minutes M to the first line to bound each call).
set -eu
OUT=${1:-runs/expert_qpg}; SEED=${2:-0}
python -m train.expert --preset qpg --seed "$SEED" --phases 0:4890 100:1323 300:3532 300:1200 --out "$OUT"
for suite in train real; do
  python -m train.evaluate --checkpoint "$OUT" --suite $suite --episodes 1000 --seed 0 --json "$OUT/eval_mjx_$suite.json"
done
