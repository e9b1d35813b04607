# usage (device tool, carry the wheels of .whl): bash docs/results/stage2/s29_job.sh [M] [LR] [T]
# Stage 2's critic ablations as QPG fine-tunes of the distilled CNN + GRU (runs/s29/student: the twenty-eighth
# session's nine-round DAgger student, 0.031 over 1,000 MJX train-suite episodes; committed as its actor alone): three runs at once on the one
# card, for the same M minutes of training each (default 7), SPEC's 1,024 environments and h = 64, MJX physics,
# actor learning rate LR (default SPEC's 5e-4), evaluated every E (default 50) iterations on 256 train-suite episodes:
#   warm   --critic-from pretrained/expert_track --set init_from=STUDENT   (the method: the teacher's critic, trained on)
#   cold   ... --cold-start                                               (the student's actor alone, critic from scratch)
#   frozen ... --frozen-critic                                            (the teacher's critic, kept fixed)
#   warmfit  warm, the actor held for the first AW (default 200) iterations while the critic fits the student's flights
#   dagger   warm, the actor's loss the on-policy imitation of the teacher alone (teacher_weight TW, default 1, and
#            qpg_weight 0: DAgger on QPG's own rollouts; the critic trained on the flights as in warm)
#   mix      warm with that imitation term added to QPG's loss (teacher_weight TW)
#   dagger4  dagger with IE (default 4) further passes of IM (default 4) Adam steps on each rollout's imitation loss
#            (imitation_epochs / imitation_minibatches, DEVIATIONS 27)
# XTRA="--set ..." adds settings to every run (e.g. SPEC's starts alone: --set env.start_near_gate=0 --set env.start_past_gate=0).
# D=DIR fine-tunes the student in DIR instead (e.g. runs/s15/dist, left by s29_dist.sh on a warm machine), PK=PACKED
# unpacks it there first (e.g. D=runs/s32/dagger PK=docs/results/stage2/s32_h100/dagger: the DAgger actor).
# V="warm" (or any of the four) runs only those: at once they share the card at about 2.5-3 s an iteration each
# against 405 ms alone (twenty-ninth session), so run one a call, or several with SEQ=1: one after another in the
# call, each for M minutes. Every process stops at T s (default 570). Brings back, one archive a run (ft_RUN.tgz),
# each run's config, metrics.csv, eval.csv, log tail and last checkpoint.
source scripts/device_setup.sh > /dev/null || exit 1
unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# XLA's persistent cache: runs of one call that compile the same program (warm and cold) compile it once
export JAX_COMPILATION_CACHE_DIR=$PWD/runs/s29/jax_cache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=2
M=${1:-7}; LR=${2:-5e-4}; T=${3:-570}; S=$SECONDS
D=${D:-runs/s29/student}  # D= another student's run directory (e.g. runs/s15/dist after s29_dist.sh on the same machine); by default from its actor (s28_h200/dist/actor.msgpack, written by s29_student.py pack) and the teacher
# PK=PACKED: the packed actor that D is unpacked from when D holds no run (s29_student.py; by default, for the
# default D, the student's); e.g. D=runs/s32/dagger PK=docs/results/stage2/s32_h100/dagger for the DAgger actor
[ -z "$PK" ] && [ "$D" = runs/s29/student ] && PK=docs/results/stage2/s28_h200/dist
[ -f $D/policy.msgpack ] || [ -z "$PK" ] || python3 docs/results/stage2/s29_student.py unpack $PK $D 2>&1 | grep -v -i warp
[ -f $D/policy.msgpack ] || { echo "no $D/policy.msgpack"; exit 1; }
C="--critic-from pretrained/expert_track --set init_from=$D --set env.lowdim_prev_action=false --physics mjx
   --num-envs 1024 --horizon 64 --iterations 100000 --eval-every ${E:-50} --eval-envs 256 --max-minutes $M --set actor_lr=$LR $XTRA"
for v in ${V:-warm cold frozen}; do
  case $v in warm) X="" ;; cold) X="--cold-start" ;; frozen) X="--frozen-critic" ;;
    warmfit) X="--set actor_warmup=${AW:-200} --set value_grad_warmup=${AW:-200}" ;;
    dagger) X="--set teacher_from=pretrained/expert_track --set teacher_weight=${TW:-1} --set qpg_weight=0" ;;
    mix) X="--set teacher_from=pretrained/expert_track --set teacher_weight=${TW:-1}" ;;
    dagger4) X="--set teacher_from=pretrained/expert_track --set teacher_weight=${TW:-1} --set qpg_weight=0
                --set imitation_epochs=${IE:-4} --set imitation_minibatches=${IM:-4}" ;; esac
  if [ -n "$SEQ" ]; then timeout $T python3 -m train.visual $C $X --out runs/s29/ft_$v > runs/s29/ft_$v.log 2>&1
  else timeout $T python3 -m train.visual $C $X --out runs/s29/ft_$v > runs/s29/ft_$v.log 2>&1 & fi
done
wait; echo "runs ended at $((SECONDS - S)) s"; nvidia-smi --query-gpu=name,memory.used --format=csv
best=""; top=0.031
for v in ${V:-warm cold frozen}; do
  mkdir -p $OUT/ft_$v; cp runs/s29/ft_$v/{config.json,metrics.csv,eval.csv} $OUT/ft_$v/ 2>/dev/null
  grep -v -i warp runs/s29/ft_$v.log | tail -60 > $OUT/ft_$v/train.log
  echo "== $v"; tail -3 $OUT/ft_$v/train.log; cat runs/s29/ft_$v/eval.csv 2>/dev/null | cut -c1-160
  last=$(tail -1 runs/s29/ft_$v/eval.csv 2>/dev/null | python3 -c "import sys,csv; r=list(csv.reader(sys.stdin)); print(r[0][3] if r else 0)" 2>/dev/null)
  python3 -c "import sys; sys.exit(0 if float('${last:-0}' or 0) > $top else 1)" 2>/dev/null && { best=$v; top=$last; }
done
[ -n "$best" ] && echo "best: $best ($top)"
# every run's last checkpoint (8 MB: actor and critics), so its flights and its critic can be read on the CPU
for v in ${V:-warm cold frozen}; do cp runs/s29/ft_$v/policy.msgpack $OUT/ft_$v/ 2>/dev/null; done
# one archive a run (at most 8 files a call; an 8 MB checkpoint each, the tool's limit 16 MiB a file)
(cd $OUT && for d in ft_*/; do tar czf ${d%/}.tgz ${d%/} && rm -rf ${d%/}; done); ls -la $OUT; echo "end at $((SECONDS - S)) s"
