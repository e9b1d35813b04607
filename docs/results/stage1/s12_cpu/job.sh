source scripts/device_setup.sh || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage: bash runs/s12/job.sh T N GROW...   (T: seconds for the whole call, N: planned starts)
T=${1:-590}; N=${2:-2048}; shift 2; GROW=${@:-4096}; S=$(date +%s); el(){ echo $(( $(date +%s) - S )); }
mkdir -p logs runs/s12; nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
SLIM='import numpy as np,sys; d=dict(np.load(sys.argv[1])); np.savez_compressed(sys.argv[2], obs=d["obs"][:, :1], action=d["action"][:, :200], feasible=d["feasible"], gate_roll_deg=d["gate_roll_deg"])'
timeout $(( T - 150 )) python3 -m train.bc --plans docs/results/feasibility/mjx_400.json --starts $N --seed 0 --chunk 4096 \
  --demos runs/s9/yaw_101.npz runs/s9/yaw_102.npz runs/cpu/demos48_yaw_tail.npz --demos-seeds 101 102 7 \
  --track --physics jax --hidden 256 256 256 --updates 8000 --track-rounds 0 --track-rollouts 2 --track-mirror \
  --track-grow $GROW --track-library-out runs/s12/lib_g.npz --demos-out runs/s12/p0.npz --out runs/s12/g0 2>&1 \
  | grep -v warp | tee logs/track.log
echo "track done at $(el) s"; cp logs/track.log $OUT/
[ -f runs/s12/p0.npz ] && python3 -c "$SLIM" runs/s12/p0.npz $OUT/p0_slim.npz
[ -f runs/s12/lib_g.npz ] && split -b 15M runs/s12/lib_g.npz $OUT/lib_g.npz.part_
C=runs/s12/g0; [ -f $C/policy.msgpack ] || C=$(ls -d runs/s12/g0/round* 2>/dev/null | sort | tail -1)
if [ -n "$C" ] && [ -f $C/policy.msgpack ]; then
  echo "evaluating $C"; R=$(( T - $(el) - 15 ))
  timeout $R python3 -m train.evaluate --checkpoint $C --episodes 1000 --json $C/eval_1000_train.json > logs/ev.log 2>&1 & p=$!
  timeout $R python3 -m train.evaluate --checkpoint $C --episodes 1000 --suite real --json $C/eval_1000_real.json > logs/evr.log 2>&1; wait $p
  grep -v warp logs/ev.log | tail -6; grep -v warp logs/evr.log | tail -6
fi
tar czf $OUT/g0.tgz runs/s12/g0 logs 2>/dev/null; ls -la $OUT; echo "end at $(el) s"
