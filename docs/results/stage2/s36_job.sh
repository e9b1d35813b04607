source scripts/device_setup.sh > /dev/null || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage (device tool, carry .whl): bash docs/results/stage2/s36_job.sh [EPISODES [STEPS [UPDATES [MINUTES [ROUNDS [FLY [T]]]]]]]
# The state-reading visual policy (train.readout, DEVIATIONS 30) at GPU scale: ROUNDS rounds (default 2) of EPISODES
# flights (default 6,144) of their first STEPS steps (default 200: the crossing near step 80, then the hover; packed
# masks, about 3.9 GB a round), round 0 by the expert, round 1 half by the readout policy itself; after each round
# UPDATES draws of 32 episodes (default 4,500, the rate decayed to zero over them; MINUTES caps each fit, default 2.2)
# on every round's flights, the corners, the velocity and the gate-relative yaw read, every step alive fitted. Then
# the policy (the frozen expert on the reading, nothing privileged read) over FLY MJX episodes (default 1,000) of the
# train and real suites (train.evaluate). T: the whole command's limit in seconds (default 580). Files: $OUT/readout
# (the run directory, 3 MB), readout.log, ev_{train,real}.json / .log.
E=${1:-6144}; S=${2:-200}; U=${3:-4500}; M=${4:-2.2}; R=${5:-2}; F=${6:-1000}; T=${7:-580}
timeout $T bash -c "
python3 -m train.readout --out $OUT/readout --episodes $E --steps $S --updates $U --batch 32 --rounds $R \
  --max-minutes $M --chunk 1024 --physics jax 2>&1 | grep -v -i warp | tee $OUT/readout.log
for s in train real; do
  python3 -m train.evaluate --checkpoint $OUT/readout --episodes $F --suite \$s --batch 250 --json $OUT/ev_\$s.json \
    2>&1 | grep -v -i -e warp -e ' episodes$' | tee $OUT/ev_\$s.log
done"
nvidia-smi --query-gpu=name,memory.used --format=csv
