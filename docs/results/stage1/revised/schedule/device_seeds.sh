# The committed expert's recipe (reproduce.sh: `train.expert --preset qpg --phases ...`) for several seeds at once on
# one GPU, in calls of the device tool of at most MINUTES of training each; carry .whl and, from the second call on,
# runs/seeds:
#   bash docs/results/stage1/revised/schedule/device_seeds.sh MINUTES SEED [SEED ...]
# Seed S trains in runs/seeds/s<S> (its phases in phase1..phase4); a call stopped by the time limit resumes on the
# next. A seed whose phases are complete (runs/seeds/s<S>/policy.msgpack, the result) is evaluated once (1,000 MJX
# episodes per suite, seed 0). runs/seeds comes back as $OUT/seeds.tgz.
source scripts/device_setup.sh > /dev/null || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
M=$1; shift; mkdir -p runs/seeds
trap 'tar czf $OUT/seeds.tgz --exclude=checkpoint.msgpack.tmp --exclude=tb runs/seeds; ls -la $OUT' EXIT
seed() {
  local s=$1 d=runs/seeds/s$1
  python3 -m train.expert --preset qpg --seed $s --phases 0:4890 100:1323 300:3532 300:1200 --max-minutes $M \
    --out $d 2>&1 | grep -v -i warp | grep -v "^\[" >> $d.log
  [ -f $d/policy.msgpack ] || return 0
  for suite in train real; do
    [ -f $d/eval_mjx_$suite.json ] && continue
    python3 -m train.evaluate --checkpoint $d --suite $suite --episodes 1000 --seed 0 --json $d/eval_mjx_$suite.json \
      2>&1 | grep -v -i warp | grep success | head -1 | sed "s/^/s$s /"
  done
}
for s in "$@"; do seed $s & done; wait
