source scripts/device_setup.sh || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage: bash runs/s12/job_plan.sh T N   (T: seconds for the whole call, N: planned starts). Plans only: returns the
# plan library (the carried demonstrations' feasible plans, the N new ones, all mirrored) as soon as it is written.
T=${1:-480}; N=${2:-2048}; S=$(date +%s); el(){ echo $(( $(date +%s) - S )); }
mkdir -p logs runs/s12
python3 -m train.bc --plans docs/results/feasibility/mjx_400.json --starts $N --seed 0 --chunk $N \
  --demos runs/s9/yaw_101.npz runs/s9/yaw_102.npz runs/cpu/demos48_yaw_tail.npz --demos-seeds 101 102 7 \
  --track --physics jax --hidden 256 256 256 --updates 8000 --track-rounds 0 --track-rollouts 2 --track-mirror \
  --track-library-out runs/s12/lib_p.npz --demos-out runs/s12/p0.npz --out runs/s12/p0run > logs/plan.log 2>&1 & P=$!
while [ ! -f runs/s12/lib_p.npz ] && kill -0 $P 2>/dev/null && [ $(el) -lt $(( T - 30 )) ]; do sleep 5; done
kill $P 2>/dev/null; sleep 2; grep -v warp logs/plan.log | tail -8; echo "library at $(el) s"
[ -f runs/s12/lib_p.npz ] && split -b 15M runs/s12/lib_p.npz $OUT/lib_p.npz.part_
cp logs/plan.log $OUT/; ls -la $OUT
