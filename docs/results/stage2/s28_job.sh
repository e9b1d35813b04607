# usage (device tool, carry .whl): bash docs/results/stage2/s28_job.sh T [B]: with B = 1 first one stage-2 QPG iteration
# timed (1,024 environments, h = 64, two cameras, MJX) with the device's peak memory (s25_job.sh's first part), then the
# prepared distillation (s15_job_dist.sh, the nineteenth session's remedies: σ = 0.1, no previous action) in what is left
# of T s. A later call on the same warm machine resumes the rounds with their flight files (runs/ stays there).
T=${1:-540}; t0=$SECONDS
if [ "${2:-0}" = 1 ]; then bash docs/results/stage2/s25_job.sh 0 || exit 1; fi
mkdir -p runs/s15 && cp docs/results/stage2/s15_job_dist.sh runs/s15/job_dist.sh
DT=${DT:-20} bash runs/s15/job_dist.sh $((T - (SECONDS - t0))) --rounds 6 --episodes 512 --updates 1500 --batch 64 \
  --eval-episodes 256 --chunk 512 --noise 0.1 --refresh-every 500 --physics mjx --set env.lowdim_prev_action=false
