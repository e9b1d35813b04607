source scripts/device_setup.sh || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage (device tool, carry .whl): bash docs/results/stage2/s34_job.sh [M1 [M2 [T2]]]
# Two runs sharing the card: (1) stage 1, the normalised QPG fine-tune of pretrained/expert_track with a 128-step
# window at 1,024 worlds (pure-JAX physics, the full model's gradient; M1 minutes, resumed when runs/s34/sgd_h128
# exists on the machine; M1 = 0 skips it); (2) stage 2, the GRU's reading of the gate at GPU scale (4,096 teacher flights, fit for M2
# minutes) and the teacher flown on it with MJX physics (sequence_readout.py; T2 s in all). Then the 1,000-episode
# MJX evaluation of the fine-tune is left to the next call (docs/results/stage1/s34_job2.sh).
M1=${1:-7}; M2=${2:-4}; T2=${3:-520}
mkdir -p runs/s34
[ "$M1" = 0 ] || python3 -m train.expert --preset gpu_continue --init-from pretrained/expert_track --set hidden=512,512,512 \
  --roll-start-deg 90 --set value_grad_warmup=0 --set value_grad_ramp=1 --set actor_optimizer=sgd \
  --set actor_lr=5e-4 --set update_normaliser=false --set env.grad_model=full --set eval_same_episodes=true \
  --physics jax --num-envs 1024 --horizon 128 --iterations 1000 --eval-every 20 --eval-envs 256 --seed 81 \
  --max-minutes $M1 --out runs/s34/sgd_h128 2>&1 | grep -v -i warp > $OUT/sgd_h128.log &
timeout $T2 python3 docs/results/stage2/s22_cpu/sequence_readout.py $OUT/seq_gpu.json --episodes 4096 --steps 96 \
  --updates 40000 --batch 32 --max-minutes $M2 --device-data --fly-episodes 256 --fly-physics mjx 2>&1 \
  | grep -v -i warp | tee $OUT/seq_gpu.log
wait
[ "$M1" = 0 ] || tail -5 $OUT/sgd_h128.log
cp runs/s34/sgd_h128/{config.json,metrics.csv,eval.csv} $OUT/ 2>/dev/null
nvidia-smi --query-gpu=name,memory.used --format=csv
