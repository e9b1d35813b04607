# Side-by-side arms of the `qpg` preset on one GPU (device tool, carry .whl and, to resume, runs/rev):
#   bash docs/results/stage1/revised/arms.sh MINUTES EPISODES NAME=FLAGS [NAME=FLAGS ...]
# Each arm trains `python -m train.expert --preset qpg` with its FLAGS (e.g. "--set env.w_clear=100") for MINUTES
# (resuming runs/rev/NAME when it is there), all arms at once; then each is evaluated with MJX physics on EPISODES
# episodes of the train and the real suite (seed 0). Each arm's run directory comes back as $OUT/NAME.tgz.
source scripts/device_setup.sh > /dev/null || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
M=$1; N=$2; shift 2; S=$(date +%s); mkdir -p runs/rev
names=(); for arm in "$@"; do names+=("${arm%%=*}"); done
trap 'for n in "${names[@]}"; do tar czf $OUT/$n.tgz runs/rev/$n; done; ls -la $OUT' EXIT
for arm in "$@"; do
  n=${arm%%=*}; flags=${arm#*=}
  python3 -m train.expert --preset qpg --out runs/rev/$n --max-minutes $M $flags 2>&1 \
    | grep --line-buffered -v -i warp > runs/rev/$n.train.log &
done; wait
for n in "${names[@]}"; do tail -n 4 runs/rev/$n.train.log; cp runs/rev/$n.train.log runs/rev/$n/train_$(date +%s).log; done
echo "trained at $(( $(date +%s) - S )) s"
for n in "${names[@]}"; do for s in train real; do
  timeout 240 python3 -m train.evaluate --checkpoint runs/rev/$n --episodes $N --suite $s --seed 0 \
    --json runs/rev/$n/eval_mjx_${s}.json > runs/rev/$n.ev_$s.log 2>&1 &
done; done; wait
for n in "${names[@]}"; do for s in train real; do echo "$n $s: $(grep -v -i -e warp runs/rev/$n.ev_$s.log | grep success | head -1)"; done; done
echo "end at $(( $(date +%s) - S )) s"; nvidia-smi --query-gpu=name,memory.used --format=csv
