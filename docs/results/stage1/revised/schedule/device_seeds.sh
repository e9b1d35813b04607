# The committed expert's recipe (reproduce.sh's four phases) for several seeds at once on one GPU, in calls of the
# device tool of at most MINUTES of training each; carry .whl and, from the second call on, runs/seeds:
#   bash docs/results/stage1/revised/schedule/device_seeds.sh MINUTES SEED [SEED ...]
# Each seed's phases run one after another in runs/seeds/s<SEED>/phase{1,2,3,4}; a phase stopped by the time limit
# resumes on the next call, and a phase starts only once the one before it has reached its iteration. A seed whose
# phase 4 is complete has its phase 4's best policy evaluated (1,000 MJX episodes per suite, seed 0). runs/seeds comes back as $OUT/seeds.tgz.
source scripts/device_setup.sh > /dev/null || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
M=$1; shift; S=$(date +%s); mkdir -p runs/seeds
trap 'tar czf $OUT/seeds.tgz --exclude=checkpoint.msgpack.tmp runs/seeds; ls -la $OUT' EXIT
at() { python3 -c "import csv,sys; r=list(csv.DictReader(open(sys.argv[1]))); print(r[-1]['iteration'] if r else 0)" \
  "$1/metrics.csv" 2>/dev/null || echo 0; }
seed() {
  local s=$1 d=runs/seeds/s$1 prev="" p left
  for p in "1 0 4890" "2 100 1323" "3 300 3532" "4 300 1200"; do
    set -- $p
    if [ "$(at $d/phase$1)" -lt "$3" ]; then
      left=$(awk -v m=$M -v s=$S -v n=$(date +%s) 'BEGIN{print m-(n-s)/60}')  # this call's training minutes left
      awk -v l=$left 'BEGIN{exit !(l < 1)}' && return 0
      python3 -m train.expert --preset qpg --seed $s --set env.w_clear=$2 --stop-at $3 --max-minutes $left \
        ${prev:+--init-from $prev} --out $d/phase$1 2>&1 | grep -v -i warp | grep -v "^\[" >> $d.log
      [ "$(at $d/phase$1)" -lt "$3" ] && return 0  # out of time: the next call goes on from here
    fi
    prev=$d/phase$1
  done
  for suite in train real; do
    [ -f $d/phase4/best/eval_mjx_$suite.json ] && continue
    python3 -m train.evaluate --checkpoint $d/phase4/best --suite $suite --episodes 1000 --seed 0 \
      --json $d/phase4/best/eval_mjx_$suite.json 2>&1 | grep -v -i warp | grep success | head -1 | sed "s/^/s$s /"
  done
}
for s in "$@"; do seed $s & done; wait
