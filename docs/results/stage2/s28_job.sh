# usage (device tool, carry .whl): bash docs/results/stage2/s28_job.sh T [B] [F]: with B = 1 first one stage-2 QPG
# iteration timed (1,024 environments, h = 64, two cameras, MJX) with the device's peak memory (s25_job.sh's first
# part); then, within F s (default 200; 0: skipped), pretrained/expert_track on the tracker with relative_yaw (and the
# earlier yaw_rate_std 0.02, as run in the twenty-eighth session) over
# 1,000 MJX episodes of the train and real suites; then the prepared distillation (s15_job_dist.sh, the nineteenth
# session's remedies: σ = 0.1, no previous action) in what is left of T s. A later call on the same warm machine
# resumes the rounds with their flight files (runs/ stays there).
T=${1:-540}; t0=$SECONDS
if [ "${2:-0}" = 1 ]; then bash docs/results/stage2/s25_job.sh 0 || exit 1; fi
F=${3:-200}
if [ "$F" -gt 0 ]; then
  (source scripts/device_setup.sh > /dev/null && unset XLA_PYTHON_CLIENT_MEM_FRACTION && export XLA_PYTHON_CLIENT_PREALLOCATE=false &&
   timeout $F python3 docs/results/stage2/s24_cpu/tracker_flights.py $OUT/tracker_rel_1000.json --physics mjx --episodes 1000 \
     --batch 500 --suites train real --variants tracker --set relative_yaw=1 pos_std=0.0002 yaw_rate_std=0.02 2>&1 | grep -v -i warp | tee $OUT/tracker_rel_1000.log)
fi
left=$((T - (SECONDS - t0))); echo "distillation: $left s"; [ "$left" -gt 90 ] || exit 0
mkdir -p runs/s15 && cp docs/results/stage2/s15_job_dist.sh runs/s15/job_dist.sh
DT=${DT:-20} bash runs/s15/job_dist.sh $left --rounds 6 --episodes 512 --updates 1500 --batch 64 \
  --eval-episodes 256 --chunk 512 --noise 0.1 --refresh-every 500 --physics mjx --set env.lowdim_prev_action=false
