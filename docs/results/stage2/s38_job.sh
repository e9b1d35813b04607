source scripts/device_setup.sh > /dev/null || exit 1; unset XLA_PYTHON_CLIENT_MEM_FRACTION; export XLA_PYTHON_CLIENT_PREALLOCATE=false
# usage (device tool, carry .whl and runs/s38/readout): bash docs/results/stage2/s38_job.sh [ROUNDS [MINUTES [TR [FLY [TE]]]]]
# Resumes the thirty-eighth session's pose readout (`s36_job.sh 4096 300 3600 2.0 2 1000 570 24 pose 0.3 2`, its run
# directory brought back to runs/s38/readout) up to ROUNDS rounds (default 4), each fit capped at MINUTES (default
# 2.0), the readout limited to TR seconds (default 420: a round not finished by then is lost, the run directory keeps
# the last round written); then FLY MJX episodes (default 1,000) of the train and the real suite, limited to TE
# seconds (default 160). Files: $OUT/readout, readout.log, ev_{train,real}.json / .log.
R=${1:-4}; M=${2:-2.0}; TR=${3:-420}; F=${4:-1000}; TE=${5:-160}
cp -r runs/s38/readout $OUT/readout || exit 1
timeout $TR python3 -m train.readout --out $OUT/readout --episodes 4096 --steps 300 --updates 3600 --batch 24 \
  --rounds $R --read pose --pose-std-deg 0.3 2 --max-minutes $M --chunk 1024 --physics jax 2>&1 \
  | grep --line-buffered -v -i warp | tee $OUT/readout.log
timeout $TE bash -c "
for s in train real; do
  python3 -m train.evaluate --checkpoint $OUT/readout --episodes $F --suite \$s --batch 250 --json $OUT/ev_\$s.json \
    2>&1 | grep -v -i -e warp -e ' episodes$' | tee $OUT/ev_\$s.log
done"
nvidia-smi --query-gpu=name,memory.used --format=csv
