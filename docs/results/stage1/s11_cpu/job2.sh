source scripts/device_setup.sh || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage: bash runs/s11/job2.sh T GROW ROLLOUTS UPDATES   (grow the carried CPU library, fit, evaluate 1,000 + 1,000 MJX)
T=${1:-590}; G=${2:-16384}; RO=${3:-4}; U=${4:-30000}; S=$(date +%s); el(){ echo $(( $(date +%s) - S )); }
mkdir -p logs runs/s11; nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
timeout $(( T - 140 )) python3 -m train.bc --track --track-library runs/s11/lib16.npz --seed 10 --chunk 8192 \
  --physics jax --hidden 256 256 256 --updates $U --track-rounds 0 --track-rollouts $RO \
  --track-grow $G --track-library-out runs/s11/lib_gpu.npz --out runs/s11/g1 2>&1 | grep -v warp | tee logs/track.log
echo "track done at $(el) s"; cp logs/track.log $OUT/
[ -f runs/s11/lib_gpu.npz ] && python3 -c "import numpy as np,sys; d=dict(np.load(sys.argv[1])); d['action']=d['action'].astype(np.float16); np.savez_compressed(sys.argv[2], **d)" runs/s11/lib_gpu.npz runs/s11/lib_gpu16.npz && split -b 15M runs/s11/lib_gpu16.npz $OUT/lib_gpu16.npz.part_
C=runs/s11/g1; [ -f $C/policy.msgpack ] || C=$(ls -d runs/s11/g1/round* 2>/dev/null | sort | tail -1)
if [ -n "$C" ] && [ -f $C/policy.msgpack ]; then
  echo "evaluating $C at $(el) s"; R=$(( T - $(el) - 10 ))
  timeout $R python3 -m train.evaluate --checkpoint $C --episodes 1000 --json $C/eval_1000_train.json > logs/ev.log 2>&1 & p=$!
  timeout $R python3 -m train.evaluate --checkpoint $C --episodes 1000 --suite real --json $C/eval_1000_real.json > logs/evr.log 2>&1; wait $p
  grep -v warp logs/ev.log | tail -6; grep -v warp logs/evr.log | tail -6
fi
tar czf $OUT/g1.tgz runs/s11/g1 logs 2>/dev/null; ls -la $OUT; echo "end at $(el) s"
