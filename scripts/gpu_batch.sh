#!/bin/bash
# Fifth-session device batch: seven stage-1 runs (3 QPG seeds, a continuation, 3 baselines) sharing one GPU (resumable: run again with the runs carried).
#   bash scripts/gpu_batch.sh MINUTES [EXTRA...]     (EXTRA: appended to every command, for a CPU smoke test)
M=${1:-8}; shift
EXTRA="$*"
R=${RUNS:-runs/s5g}
mkdir -p "$R"
export XLA_PYTHON_CLIENT_PREALLOCATE=false
T=$(python3 -c "print(int($M * 60 + 90))")
run() {  # name, args...
  local name=$1; shift
  timeout "$T" python3 -m train.expert "$@" --max-minutes "$M" --out "$R/$name" $EXTRA >>"$R/$name.log" 2>&1 &
}
# QPG, continued from the committed expert at ±60° with the miss termination on (fresh optimisers)
run cont --preset gpu --seed 10 --iterations 3500 --set init_from=pretrained/expert --set roll_start_deg=60 \
  --set actor_lr=2e-4 --set critic_lr=1e-3 --set value_grad_warmup=0 --set value_grad_ramp=0
# QPG seeds of the gpu preset (miss termination on)
run qpg_s0 --preset gpu --seed 0
run qpg_s1 --preset gpu --seed 1
run qpg_s2 --preset gpu --seed 2
# baselines, same environment and curriculum
run novg --preset gpu --seed 1 --no-value-grad
run bptt --preset gpu --seed 1 --no-critic --horizon 500 --iterations 600
run ppo --preset gpu --seed 1 --algo ppo
wait
for f in "$R"/*.log; do echo "== $f"; tail -n 4 "$f"; done
