source scripts/device_setup.sh || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage (device tool, carry .whl): bash docs/results/stage2/s25_job.sh [T]: one stage-2 QPG iteration timed
# (1,024 environments, h = 64, two cameras, MJX) with the device's peak memory, then s24_job_tracker.sh's flights
# (pretrained/expert_track on the tracker and alone, 1,000 MJX episodes of each suite) in what is left of T s
T=${1:-520}; t0=$SECONDS
timeout 200 python3 -m mjx_gap.bench --only visual --iter-envs 1024 --visual-horizon 64 --json $OUT/visual_bench.json \
  2>&1 | grep -v -i warp | tee $OUT/visual_bench.log
left=$((T - (SECONDS - t0))); echo "tracker flights: $left s"
if [ "$left" -gt 30 ]; then bash docs/results/stage2/s24_job_tracker.sh "$left"; fi
