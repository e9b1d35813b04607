# usage (device tool, carry the wheels of .whl): bash docs/results/stage2/s29_dist.sh [T] [ROUNDS]
# A longer fit of the twenty-eighth session's nine-round DAgger student (rebuilt by s29_student.py from s28_h200/dist/actor.msgpack):
# train.distill --init-from it, 6,000 updates a round at lr 1e-3 (it had 1,500 at 3e-4, its loss still falling),
# otherwise the twenty-eighth session's options (512 episodes a round, σ = 0.1, no previous action, MJX), ROUNDS
# rounds (default 3) within T s (default 585), then the student over EV (default 500) MJX episodes of each suite.
source scripts/device_setup.sh > /dev/null || exit 1
T=${1:-585}; R=${2:-3}
[ -f runs/s29/student/policy.msgpack ] || python3 docs/results/stage2/s29_student.py unpack docs/results/stage2/s28_h200/dist runs/s29/student 2>&1 | grep -v -i warp
mkdir -p runs/s15 && cp docs/results/stage2/s15_job_dist.sh runs/s15/job_dist.sh
DT=${DT:-110} EV=${EV:-500} bash runs/s15/job_dist.sh $T --init-from runs/s29/student --rounds $R --episodes 512 \
  --updates 6000 --lr 1e-3 --batch 64 --eval-episodes 256 --chunk 512 --noise 0.1 --refresh-every 500 --physics mjx \
  --set env.lowdim_prev_action=false
