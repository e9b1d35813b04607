# Device run: benchmark rows of the gated collision path (same card as the baseline rows), then two stage-1
# curriculum runs side by side (MJX physics, 1,024 envs), resumable: pass RESUME=DIR holding g_scratch/ g_ft/.
# usage (device): source scripts/device_setup.sh && bash scripts/device_stage1_curriculum.sh [bench]
set -u
T0=$(date +%s)
LIMIT=${LIMIT:-560}
if [ "${1:-}" = "bench" ]; then
  timeout 170 python3 -m mjx_gap.bench --sizes 4096 16384 --only steps --json $OUT/bench_steps.json 2>&1 | grep -v warp
  timeout 120 python3 -m mjx_gap.bench --only iterations --iter-envs 1024 --json $OUT/bench_iter.json 2>&1 | grep -v warp
fi
for r in g_scratch g_ft; do
  if [ -n "${RESUME:-}" ] && [ -d "$RESUME/$r" ]; then cp -r "$RESUME/$r" "$OUT/$r"; fi
done
LEFT=$(( LIMIT - ($(date +%s) - T0) - 75 ))
MIN=$(python3 -c "print(max(0.5, $LEFT / 60))")
echo "training for $MIN minutes"
export XLA_PYTHON_CLIENT_MEM_FRACTION=0.4
COMMON="--preset cpu --num-envs 1024 --iterations 6000 --eval-every 100 --eval-envs 256 --physics mjx
  --gate-roll-max-deg 90 --max-minutes $MIN --set env.collision_capacity=0.25 --set roll_curriculum=true
  --set roll_step_deg=10 --set roll_threshold=0.6 --set env.near_gate_roll_slack=0.26 --set env.start_near_gate=0.4
  --set env.near_gate_ballistic=0.5 --set env.near_gate_distance=0.3,0.7 --set env.near_gate_speed=2.0,3.0
  --set env.start_past_gate=0.1"
python3 -m train.expert $COMMON --out $OUT/g_scratch --set roll_start_deg=0 > $OUT/g_scratch.log 2>&1 &
python3 -m train.expert $COMMON --out $OUT/g_ft --set init_from=runs/snap/bal30 --set roll_start_deg=30 \
  --set value_grad_warmup=0 --set value_grad_ramp=1 --set actor_lr=2e-4 --set critic_lr=1e-3 \
  > $OUT/g_ft.log 2>&1 &
wait
for r in g_scratch g_ft; do echo "== $r"; grep -E "curriculum|eval @" $OUT/$r.log | tail -6; tail -2 $OUT/$r.log; done
rm -f $OUT/*/checkpoint.msgpack.tmp
