source scripts/device_setup.sh || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage (device tool, carry .whl): bash docs/results/stage2/s23_job_moments.sh [T]: the mask-moment readout of the gate
# and the velocity (s23_cpu/moment_readout.py) at GPU size, two DAgger rounds on its own flights, then the teacher
# flown on its estimates (the student's inputs only) over 1,000 MJX episodes of the train and real suites (T s in all)
T=${1:-540}
timeout $T python3 docs/results/stage2/s23_cpu/moment_readout.py $OUT/moments_gpu.json --history 8 --deltas --after --velocity \
  --width 512 --episodes 2048 --steps 192 --updates 30000 --batch 1024 --dagger-rounds 2 --dagger-updates 10000 \
  --fly-episodes 1000 --suites train real --eval-physics mjx --eval-seed 0 --eval-batch 500 --variants readout_relative_yaw \
  2>&1 | grep -v -i warp | tee $OUT/moments_gpu.log
nvidia-smi --query-gpu=name,memory.used --format=csv
