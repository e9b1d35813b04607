source scripts/device_setup.sh > /dev/null || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage (device tool, carry .whl; on the machine that ran docs/results/stage2/s34_job.sh, whose runs/s34/sgd_h128 it
# resumes): bash docs/results/stage1/s34_job2.sh [M1 [N]]: M1 more minutes of the 128-step normalised fine-tune (the
# same command, so the same config), then its actor over N (default 1,000) MJX episodes of each suite, seed 0.
M1=${1:-6}; N=${2:-1000}; S=$SECONDS
[ -f runs/s34/sgd_h128/checkpoint.msgpack ] || { echo "no runs/s34/sgd_h128 to resume"; exit 1; }
if [ "$M1" != 0 ]; then
python3 -m train.expert --preset gpu_continue --init-from pretrained/expert_track --set hidden=512,512,512 \
  --roll-start-deg 90 --set value_grad_warmup=0 --set value_grad_ramp=1 --set actor_optimizer=sgd \
  --set actor_lr=5e-4 --set update_normaliser=false --set env.grad_model=full --set eval_same_episodes=true \
  --physics jax --num-envs 1024 --horizon 128 --iterations 1000 --eval-every 20 --eval-envs 256 --seed 81 \
  --max-minutes $M1 --out runs/s34/sgd_h128 2>&1 | grep -v -i warp > $OUT/sgd_h128_call2.log
tail -4 $OUT/sgd_h128_call2.log
fi
cp runs/s34/sgd_h128/{config.json,metrics.csv,eval.csv} $OUT/
for s in train real; do
  python3 -m train.evaluate --checkpoint runs/s34/sgd_h128 --episodes $N --suite $s --json $OUT/eval_${N}_$s.json \
    2>&1 | grep -v -i 'warp\|episodes$'
done
echo "end at $((SECONDS - S)) s"; nvidia-smi --query-gpu=name,memory.used --format=csv
