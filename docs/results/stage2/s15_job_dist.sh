source scripts/device_setup.sh || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage: bash runs/s15/job_dist.sh T [distill args...]: distil pretrained/expert_track (resumes runs/s15/dist if carried),
# (the tarball leaves out the flight files: tens of MB) then evaluate the student over EV (default 1,000) MJX episodes of the train and real suites with the time left (DT s, default 150).
T=${1:-560}; shift; S=$(date +%s); el(){ echo $(( $(date +%s) - S )); }
mkdir -p runs/s15
# XLA's persistent cache: carried in (runs/s15/jax_cache) when an earlier call brought it back, saving its compiles
export JAX_COMPILATION_CACHE_DIR=$PWD/runs/s15/jax_cache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=2
timeout $(( T - ${DT:-150} )) python3 -m train.distill --teacher pretrained/expert_track --out runs/s15/dist "$@" 2>&1 | grep -v warp | tee runs/s15/dist.log
echo "distill ended at $(el) s"; nvidia-smi --query-gpu=memory.used --format=csv
R=$(( T - $(el) - 10 ))
if [ -f runs/s15/dist/policy.msgpack ] && [ $R -gt 40 ]; then
  for SU in train real; do
    timeout $R python3 -m train.evaluate --checkpoint runs/s15/dist --episodes ${EV:-1000} --suite $SU --json runs/s15/dist/eval_${EV:-1000}_$SU.json > runs/s15/dist/ev_$SU.log 2>&1 & done; wait
  for SU in train real; do grep -v warp runs/s15/dist/ev_$SU.log | tail -4; done
fi
tar czf $OUT/dist.tgz --exclude=flights runs/s15/dist runs/s15/dist.log
du -sh runs/s15/jax_cache; tar czf /tmp/cache.tgz runs/s15/jax_cache
[ $(( $(stat -c %s $OUT/dist.tgz) + $(stat -c %s /tmp/cache.tgz) )) -lt 16000000 ] && cp /tmp/cache.tgz $OUT/
ls -la $OUT; echo "end at $(el) s"
