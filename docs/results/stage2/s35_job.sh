source scripts/device_setup.sh > /dev/null || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage (device tool, carry .whl): bash docs/results/stage2/s35_job.sh [EPISODES [STEPS [UPDATES [MINUTES [FLY [T]]]]]]
# The thirty-fifth session's next step for the CNN + GRU reading of the gate (s22_cpu/sequence_readout.py): EPISODES
# teacher flights of their first STEPS steps (default 6,144 x 160: about 25 GB of masks on the card; the crossing comes
# near step 80, so about half the steps lie after it), a fit of UPDATES draws of 32 episodes with the rate decayed to
# zero (default 9,500; MINUTES caps it, default 3.5), the steps after the crossing fitted too, so that the teacher can
# fly whole episodes on the reading with no oracle switch, and the body velocity and the attitude (yaw from the
# gate's) read too (--read-state), so that the teacher reads nothing the student lacks; the readout is written to
# $OUT/readout (3 MB) and the teacher flown on it over FLY MJX episodes (default 1,000) of the train and real suites,
# also on its corners alone (the JSON is written after each suite). T: the whole command's limit in seconds (default
# 570). Beyond STEPS the readout runs on steps it was not fitted to (the hover until the episode's 500th).
E=${1:-6144}; S=${2:-160}; U=${3:-9500}; M=${4:-3.5}; F=${5:-1000}; T=${6:-570}
timeout $T python3 docs/results/stage2/s22_cpu/sequence_readout.py $OUT/seq_after.json --episodes $E --steps $S \
  --updates $U --batch 32 --lr-decay --max-minutes $M --device-data --fit-after-crossing --read-state --save $OUT/readout \
  --fly-episodes $F --fly-batch 250 --fly-suites train real --fly-physics mjx 2>&1 | grep -v -i warp | tee $OUT/seq_after.log
nvidia-smi --query-gpu=name,memory.used --format=csv
