source scripts/device_setup.sh || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage: bash runs/s13/job_all.sh T N U   (T: seconds for the whole call, N: planned starts, U: fit updates)   [OS="60 2": train.bc --track-oversample 60 2 in the fit]
# 1. plan N starts and return the plan library (the N new feasible plans, mirrored) at once;
# 2. with the time left, fit pretrained/expert_track further (its own layer sizes) on that library and the 4,302-plan
#    one where runs/s11/lib_4302.npz is carried (a fresh checkout has none), then evaluate the fit over 1,000 MJX episodes of the train and real suites. Prepared, not run (no device).
T=${1:-570}; N=${2:-3072}; U=${3:-32000}; S=$(date +%s); el(){ echo $(( $(date +%s) - S )); }
mkdir -p logs runs/s13
python3 -m train.bc --plans docs/results/feasibility/mjx_400.json --starts $N --seed 0 --chunk ${C:-1024} \
  --track --physics jax --hidden 256 256 256 --updates 8000 --track-rounds 0 --track-rollouts 2 --track-mirror \
  --track-library-out runs/s13/lib_p.npz --out runs/s13/p0run > logs/plan.log 2>&1 & P=$!
while [ ! -f runs/s13/lib_p.npz ] && kill -0 $P 2>/dev/null && [ $(el) -lt $(( T - 30 )) ]; do sleep 5; done
kill $P 2>/dev/null; sleep 2; grep -v warp logs/plan.log | tail -6; echo "library at $(el) s"
[ -f runs/s13/lib_p.npz ] || { cp logs/plan.log $OUT/; exit 1; }
split -b 15M runs/s13/lib_p.npz $OUT/lib_p.npz.part_; cp logs/plan.log $OUT/
R=$(( T - $(el) - 110 )); [ $R -gt 120 ] || { echo "no time left to fit"; exit 0; }
LIBS=runs/s13/lib_p.npz; [ -f runs/s11/lib_4302.npz ] && LIBS="runs/s11/lib_4302.npz $LIBS"   # the older library only where carried
FIT="python3 -m train.bc --track-library $LIBS --track --physics jax --track-rounds 0 --track-rollouts 2 ${OS:+--track-oversample $OS}"
timeout $R $FIT --init-from pretrained/expert_track --keep-normaliser --lr 2e-4 --updates $U --seed 9 --out runs/s13/gfit \
  > logs/fit.log 2>&1; grep -v warp logs/fit.log | tail -3; echo "fit done at $(el) s"
R=$(( T - $(el) - 10 )); P=""
for G in runs/s13/gfit; do [ -f $G/policy.msgpack ] || continue
  for SU in train real; do
    timeout $R python3 -m train.evaluate --checkpoint $G --episodes 1000 --suite $SU --json $G/eval_1000_$SU.json > $G/ev_$SU.log 2>&1 & P="$P $!"
  done; done; wait $P
for f in runs/s13/g*/ev_*.log; do echo $f; grep -v warp $f | tail -3; done
tar czf $OUT/gfit.tgz runs/s13/gfit logs 2>/dev/null; ls -la $OUT; echo "end at $(el) s"
