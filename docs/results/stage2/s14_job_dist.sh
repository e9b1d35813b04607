source scripts/device_setup.sh || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage: bash runs/s14/job_dist.sh T [distill args...]: distil pretrained/expert_track (resumes runs/s14/dist if carried),
# then evaluate the student over 1,000 MJX episodes of the train and real suites with the time left.
T=${1:-560}; shift; S=$(date +%s); el(){ echo $(( $(date +%s) - S )); }
mkdir -p runs/s14
timeout $(( T - 150 )) python3 -m train.distill --teacher pretrained/expert_track --out runs/s14/dist "$@" 2>&1 | grep -v warp | tee runs/s14/dist.log
echo "distill ended at $(el) s"; nvidia-smi --query-gpu=memory.used --format=csv
R=$(( T - $(el) - 10 ))
if [ -f runs/s14/dist/policy.msgpack ] && [ $R -gt 40 ]; then
  for SU in train real; do
    timeout $R python3 -m train.evaluate --checkpoint runs/s14/dist --episodes 1000 --suite $SU --json runs/s14/dist/eval_1000_$SU.json > runs/s14/dist/ev_$SU.log 2>&1 & done; wait
  for SU in train real; do grep -v warp runs/s14/dist/ev_$SU.log | tail -4; done
fi
tar czf $OUT/dist.tgz runs/s14/dist runs/s14/dist.log; ls -la $OUT; echo "end at $(el) s"
