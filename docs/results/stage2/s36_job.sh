source scripts/device_setup.sh > /dev/null || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage (device tool, carry .whl): bash docs/results/stage2/s36_job.sh [EPISODES [STEPS [UPDATES [MINUTES [ROUNDS [FLY [T [BATCH [READ [PSI_STD PHI_STD]]]]]]]]]]
# The state-reading visual policy (train.readout, DEVIATIONS 30) at GPU scale: ROUNDS rounds (default 2) of EPISODES
# flights (default 4,096) of their first STEPS steps (default 300: the crossing near step 80, then 220 steps of the
# approach to the goal and the hover, so that the GRU is fitted well into the hold; packed masks, about 3.9 GB a
# round), round 0 by the expert, round 1 half by the readout policy itself; after each round UPDATES draws of BATCH
# episodes (defaults 3,600 and 24, the rate decayed to zero over them; MINUTES caps each fit, default 2.0) on every
# round's flights, the corners, the velocity and the gate-relative yaw read (READ state, the default; READ pose: the
# gate's pose alone, the velocity the tracker's filter, thirty-seventh session; PSI_STD PHI_STD, default 0 0: the
# filter's --pose-std-deg), every step alive fitted (with READ pose: every step whose mask shows the gate). Then the policy
# (the frozen expert on the reading, nothing privileged read) over FLY MJX episodes (default 1,000) of the train and
# then the real suite (train.evaluate; each suite's JSON written when it is done). T: the whole command's limit in
# seconds (default 570; estimated: 30 + 55 s of flights, 2 x 120 s of fit, about 100 s of evaluation, compilation).
# Files: $OUT/readout (the run directory, 3 MB), readout.log, ev_{train,real}.json / .log. To add a round in a later
# call: copy the returned readout/ to runs/s36/readout, carry it and run
#   python3 -m train.readout --out runs/s36/readout --episodes E --steps S --updates U --batch B --rounds 3 --max-minutes M
# (the earlier rounds are flown again first: round 0 exactly, round 1 with the saved readout).
E=${1:-4096}; S=${2:-300}; U=${3:-3600}; M=${4:-2.0}; R=${5:-2}; F=${6:-1000}; T=${7:-570}; B=${8:-24}; READ=${9:-state}; PS="${10:-0} ${11:-0}"
timeout $T bash -c "
python3 -m train.readout --out $OUT/readout --episodes $E --steps $S --updates $U --batch $B --rounds $R \
  --read $READ --pose-std-deg $PS --max-minutes $M --chunk 1024 --physics jax 2>&1 | grep -v -i warp | tee $OUT/readout.log
for s in train real; do
  python3 -m train.evaluate --checkpoint $OUT/readout --episodes $F --suite \$s --batch 250 --json $OUT/ev_\$s.json \
    2>&1 | grep -v -i -e warp -e ' episodes$' | tee $OUT/ev_\$s.log
done"
nvidia-smi --query-gpu=name,memory.used --format=csv
