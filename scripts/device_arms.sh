# Several training runs side by side on one GPU, then an MJX evaluation of each (device tool; carry .whl and, to
# resume, runs/dev):
#   bash scripts/device_arms.sh MINUTES EPISODES NAME="MODULE FLAGS" [NAME="MODULE FLAGS" ...]
# e.g. warm="train.visual --critic-from pretrained/expert --physics jax". Each arm runs `python -m MODULE FLAGS
# --out runs/dev/NAME --max-minutes MINUTES` (resuming runs/dev/NAME when it is there), all arms at once; then each
# is evaluated with MJX physics on EPISODES episodes of the train and the real suite (seed 0; 0: none; each evaluation
# stopped after EVAL_TIMEOUT seconds, default 240). Each arm's run directory comes back as one file, $OUT/NAME.tgz
# (the tool returns few files), without TensorBoard events and without checkpoints over 8 MB (a visual run's would
# take the archive past the tool's 16 MiB a file). An arm of several seeds (`--seeds 0 1 2`: runs/dev/NAME/seed_K)
# comes back as one file per seed, $OUT/NAME_seed_K.tgz, and each seed is evaluated. The tool returns at most 8
# files (64 MiB together), so at most 8 runs in all; a resumed call carries ~18 MiB of runs/dev beside the tree
# and the wheels, about 3 checkpoints of the privileged trainer.
source scripts/device_setup.sh > /dev/null || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
M=$1; N=$2; shift 2; S=$(date +%s); mkdir -p runs/dev
names=(); for arm in "$@"; do names+=("${arm%%=*}"); done
runs_of() { if ls -d runs/dev/$1/seed_*/ > /dev/null 2>&1; then for d in runs/dev/$1/seed_*/; do echo ${d%/}; done
  else echo runs/dev/$1; fi; }
trap 'for n in "${names[@]}"; do for r in $(runs_of $n); do big=$(find $r -name "checkpoint.msgpack*" -size +8M | sed "s|^|--exclude=|")
  tar czf $OUT/$(echo ${r#runs/dev/} | tr / _).tgz $big --exclude=tb $r; done; done; ls -la $OUT' EXIT
for arm in "$@"; do
  n=${arm%%=*}; cmd=${arm#*=}
  python3 -m $cmd --out runs/dev/$n --max-minutes $M 2>&1 | grep --line-buffered -v -i warp > runs/dev/$n.train.log &
done; wait
for n in "${names[@]}"; do echo "== $n"; tail -n 3 runs/dev/$n.train.log
  for r in $(runs_of $n); do cp runs/dev/$n.train.log $r/train_$(date +%s).log; done; done
echo "trained at $(( $(date +%s) - S )) s"
[ "$N" -gt 0 ] && for n in "${names[@]}"; do for r in $(runs_of $n); do for s in train real; do
  timeout ${EVAL_TIMEOUT:-240} python3 -m train.evaluate --checkpoint $r --episodes $N --suite $s --seed 0 \
    --json $r/eval_mjx_${s}.json > $r/ev_$s.log 2>&1 &
done; done; done; wait
for n in "${names[@]}"; do for r in $(runs_of $n); do for s in train real; do
  echo "${r#runs/dev/} $s: $(grep -v -i -e warp $r/ev_$s.log 2>/dev/null | grep success | head -1)"; done; done; done
echo "end at $(( $(date +%s) - S )) s"; nvidia-smi --query-gpu=name,memory.used --format=csv
