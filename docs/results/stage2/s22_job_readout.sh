source scripts/device_setup.sh || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage (device tool, carry .whl): bash docs/results/stage2/s22_job_readout.sh [T1 [T2]]: at GPU scale, the GRU's
# reading of the gate over sequences and the teacher flown on it (sequence_readout.py --fly-episodes, T1 s), then
# single masks with the keypoint encoder (mask_readout.py --encoder keypoints, T2 s)
T1=${1:-330}; T2=${2:-200}
timeout $T1 python3 docs/results/stage2/s22_cpu/sequence_readout.py $OUT/seq_gpu.json --episodes 1024 --updates 6000 \
  --batch 16 --fly-episodes 256 2>&1 | grep -v -i warp | tee $OUT/seq_gpu.log
timeout $T2 python3 docs/results/stage2/s21_cpu/mask_readout.py $OUT/readout_gpu_keypoints.json --encoder keypoints \
  --episodes 1024 --every 2 --updates 20000 --batch 256 2>&1 | grep -v -i warp | tee $OUT/readout_gpu_keypoints.log
nvidia-smi --query-gpu=name,memory.used --format=csv
