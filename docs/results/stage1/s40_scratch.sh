source scripts/device_setup.sh > /dev/null || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage (device tool, carry .whl and any run directory a stage starts from):
#     bash docs/results/stage1/s40_scratch.sh DEADLINE STAGE [STAGE ...]
# The committed expert's recipe from nothing (no trained network read), timed stage by stage on one GPU:
#   "p0 NS G U LR SEED"            plans from NS starts of SPEC's reset distribution, each started from the nominal
#                                  sweep docs/results/feasibility/mjx_300_defaults.json (chain and hover inits only: no
#                                  policy in it), grown by G starts, plans at |roll| >= 60 deg twice, LQR teachers, two
#                                  DART flights each, a fresh 3 x 512 actor (and normaliser) fitted with U updates of
#                                  8,192 steps at LR -> runs/s40/p0 (pretrained/expert is read for its environment
#                                  config only: --hidden differs from its layers, so actor and critic start afresh);
#                                  planned 1,024 at a time (an H100 ran out of memory at 4,096 and 2,048); the library
#                                  is also written to runs/s40/p0_lib.npz (before the teachers and the fit)
#   "fit U LR SEED"                p0's teachers and fit again from runs/s40/p0_lib.npz (a p0 cut off after its library)
#   "iter NAME FROM N G U LR SEED" the self-refit of the thirty-ninth session: FROM's policy flies N new starts, its
#                                  successes become plans, grown by G, fitted further (normaliser kept) -> runs/s40/NAME
#   "eval NAME"                    1,000 MJX episodes of the train and the real suite (seed 0), two processes at once
#   "qpg NAME MIN SEED"            python -m train.expert --preset gpu (QPG from scratch) for MIN minutes alone
# A stage starts only if the time left before DEADLINE seconds (from the start) is enough for it (training 240 s,
# evaluation 75 s, qpg MIN minutes + 40 s) and is limited to what is left. Each stage's wall time goes to
# runs/s40/times.txt. Everything but the library comes back as one file, $OUT/s40.tgz (the device tool returns 8
# files at most). Run on 2026-12-24 (one H100, two calls on one machine; docs/HISTORY.md, the stage-1 run log, "Forty-first
# session"): 560 "p0 2048 12288 60000 1e-3 40" "eval p0", then 330 "iter i1 p0 16384 8192 60000 2e-4 41" "eval i1".
DL=$1; shift; S=$(date +%s); R=runs/s40; mkdir -p $R
# the library (about 11 MB) comes back beside the archive, and only where p0's fit did not end (16 MiB a file at most)
trap 'rm -rf $R/*/round0; tar czf $OUT/s40.tgz --exclude="*.npz" --exclude=checkpoint.msgpack $R
      [ -f $R/p0_lib.npz ] && [ ! -f $R/p0/policy.msgpack ] && cp $R/p0_lib.npz $OUT/; ls -la $OUT' EXIT
# the flags every train.bc stage shares: LQR teachers of the plans (>= 60 deg twice), two DART flights each, no DAgger
TRACK="--track --physics jax --track-oversample 60 2 --track-rollouts 2 --track-rounds 0 --batch-size 8192"
FRESH="--hidden 512 512 512 --init-from pretrained/expert"  # a fresh 3 x 512 actor; pretrained/expert's env config
left() { echo $(( DL - ($(date +%s) - S) )); }
log() {  # drop the GPU libraries' noise and the fit's per-update lines; stamp each line with the seconds since the start
  grep --line-buffered -v -i -e warp -e cuda_timer -e "  update " | while IFS= read -r l; do
    printf '%5d %s\n' $(( $(printf '%(%s)T' -1) - S )) "$l"; done
}
for st in "$@"; do
  set -- $st; kind=$1; t0=$(date +%s)
  case $kind in
    p0) need=240 ;; fit) need=120 ;; iter) need=240 ;; eval) need=75 ;; qpg) need=$(( $3 * 60 + 40 )) ;;
    *) echo "bad stage $st"; exit 1 ;;
  esac
  if [ "$(left)" -lt $need ]; then echo "skip '$st': $(left) s left"; continue; fi
  case $kind in  # the file a stage starts from
    iter) need_file=$R/$3/policy.msgpack ;; eval) need_file=$R/$2/policy.msgpack ;; fit) need_file=$R/p0_lib.npz ;;
    *) need_file= ;;
  esac
  if [ -n "$need_file" ] && [ ! -f $need_file ]; then echo "skip '$st': no $need_file"; continue; fi
  case $kind in
    p0) timeout $(left) python3 -m train.bc --plans docs/results/feasibility/mjx_300_defaults.json --starts $2 \
          $TRACK $FRESH --track-grow $3 --chunk 1024 --updates $4 --lr $5 --seed $6 \
          --track-library-out $R/p0_lib.npz --out $R/p0 2>&1 | log > $R/p0.log; name=p0 ;;
    fit) timeout $(left) python3 -m train.bc --track-library $R/p0_lib.npz $TRACK $FRESH --chunk 2048 --updates $2 \
          --lr $3 --seed $4 --out $R/p0 2>&1 | log > $R/fit.log; name=fit ;;
    iter) timeout $(left) python3 -m train.bc --init-from $R/$3 --keep-normaliser $TRACK --track-seed-policy $R/$3 $4 \
          --track-grow $5 --chunk 4096 --updates $6 --lr $7 --seed $8 --out $R/$2 2>&1 | log > $R/$2.log; name=$2 ;;
    eval) for s in train real; do
            timeout $(left) python3 -m train.evaluate --checkpoint $R/$2 --episodes 1000 --suite $s --seed 0 \
              --json $R/$2/ev_${s}.json 2>&1 | log > $R/$2/ev_${s}.log &
          done; wait; name=$2
          for s in train real; do echo "$2 $s: $(grep -v ' episodes$' $R/$2/ev_$s.log | head -1)"; done ;;
    qpg) timeout $(left) python3 -m train.expert --preset gpu --seed $4 --max-minutes $3 --out $R/$2 2>&1 | log \
          > $R/$2.log; name=$2 ;;
  esac
  dt=$(( $(date +%s) - t0 )); echo "$st: ${dt} s" | tee -a $R/times.txt
  [ "$kind" = eval ] || tail -4 $R/$name.log
done
echo "end at $(( $(date +%s) - S )) s"; nvidia-smi --query-gpu=name,memory.used --format=csv
