# Several training runs side by side on one GPU, then an MJX evaluation of each (device tool; carry .whl and, to
# resume, runs/dev):
#   bash scripts/device_arms.sh MINUTES EPISODES NAME="MODULE FLAGS" [NAME="MODULE FLAGS" ...]
# e.g. warm="train.visual --critic-from pretrained/expert --physics jax". Each arm runs `python -m MODULE FLAGS
# --out runs/dev/NAME --max-minutes MINUTES` (resuming runs/dev/NAME when it is there), all arms at once; then each
# is evaluated with MJX physics on EPISODES episodes of the train and the real suite (seed 0; 0: none; each evaluation
# stopped after EVAL_TIMEOUT seconds, default 240). Each arm's run directory comes back as one file, $OUT/NAME.tgz
# (the tool returns few files), without TensorBoard events and without checkpoints over 8 MB (a visual run's would
# take the archive past the tool's 16 MiB a file).
source scripts/device_setup.sh > /dev/null || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
M=$1; N=$2; shift 2; S=$(date +%s); mkdir -p runs/dev
names=(); for arm in "$@"; do names+=("${arm%%=*}"); done
trap 'for n in "${names[@]}"; do big=$(find runs/dev/$n -name "checkpoint.msgpack*" -size +8M | sed "s|^|--exclude=|")
  tar czf $OUT/$n.tgz $big --exclude=tb runs/dev/$n; done; ls -la $OUT' EXIT
for arm in "$@"; do
  n=${arm%%=*}; cmd=${arm#*=}
  python3 -m $cmd --out runs/dev/$n --max-minutes $M 2>&1 | grep --line-buffered -v -i warp > runs/dev/$n.train.log &
done; wait
for n in "${names[@]}"; do echo "== $n"; tail -n 3 runs/dev/$n.train.log; cp runs/dev/$n.train.log runs/dev/$n/train_$(date +%s).log; done
echo "trained at $(( $(date +%s) - S )) s"
[ "$N" -gt 0 ] && for n in "${names[@]}"; do for s in train real; do
  timeout ${EVAL_TIMEOUT:-240} python3 -m train.evaluate --checkpoint runs/dev/$n --episodes $N --suite $s --seed 0 \
    --json runs/dev/$n/eval_mjx_${s}.json > runs/dev/$n.ev_$s.log 2>&1 &
done; done; wait
for n in "${names[@]}"; do for s in train real; do echo "$n $s: $(grep -v -i -e warp runs/dev/$n.ev_$s.log 2>/dev/null | grep success | head -1)"; done; done
echo "end at $(( $(date +%s) - S )) s"; nvidia-smi --query-gpu=name,memory.used --format=csv
