# Side-by-side arms of the `cpu` preset (level gates, 800 iterations, 64 worlds, pure-JAX physics) on the CPU:
#   bash docs/results/stage1/revised/cpu_arms.sh SEED NAME=FLAGS [NAME=FLAGS ...]
# Two arms train at a time into runs/cpu/NAME_sSEED; each is then evaluated with MJX physics on 256 episodes of
# level gates (evaluation seed 0), as runs/cpu/NAME_sSEED/eval_mjx_roll0.json. "rev" in FLAGS stands for SPEC's
# revised task (the preset itself keeps the first task).
set -u
SEED=$1; shift
REV="--set env.collision_terminates=false --set env.w_collision=0 --set env.w_crash=0 --set env.miss_terminates=false"
mkdir -p runs/cpu
run() {
  local n=${1%%=*} flags=${1#*=}
  flags=${flags//rev/$REV}
  python -m train.expert --preset cpu --seed $SEED --out runs/cpu/${n}_s$SEED $flags 2>&1 | grep -v -i warp \
    > runs/cpu/${n}_s$SEED.log
  python -m train.evaluate --checkpoint runs/cpu/${n}_s$SEED --suite train --gate-roll-max-deg 0 --episodes 256 \
    --seed 0 --json runs/cpu/${n}_s$SEED/eval_mjx_roll0.json 2>&1 | grep -v -i warp | grep success \
    | sed "s/^/${n}_s$SEED /"
}
while [ $# -gt 0 ]; do
  run "$1" & [ $# -gt 1 ] && run "$2" & wait; shift; [ $# -gt 0 ] && shift
done
