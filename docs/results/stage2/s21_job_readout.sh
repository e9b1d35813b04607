source scripts/device_setup.sh || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage (device tool, carry .whl): bash docs/results/stage2/s21_job_readout.sh T [mask_readout args...]: the mask readout at GPU scale within T s
T=${1:-300}; shift
timeout $T python3 docs/results/stage2/s21_cpu/mask_readout.py $OUT/readout_gpu.json "$@" 2>&1 | grep -v -i warp | tee $OUT/readout_gpu.log
nvidia-smi --query-gpu=name,memory.used --format=csv
