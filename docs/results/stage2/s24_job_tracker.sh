source scripts/device_setup.sh || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage (device tool, carry .whl): bash docs/results/stage2/s24_job_tracker.sh [T]: pretrained/expert_track flown on
# the model-based reading of the masks (mjx_gap.estimate) over 1,000 MJX episodes of train.evaluate's train and real
# suites (seed 0), the expert alone on the same episodes beside it (T s in all)
T=${1:-540}
timeout $T python3 docs/results/stage2/s24_cpu/tracker_flights.py $OUT/tracker_mjx_1000.json --physics mjx \
  --episodes 1000 --batch 500 --suites train real --variants tracker teacher --errors 2>&1 | grep -v -i warp | tee $OUT/tracker_mjx_1000.log
nvidia-smi --query-gpu=name,memory.used --format=csv
