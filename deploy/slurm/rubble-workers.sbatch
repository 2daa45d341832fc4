#!/bin/bash
# rubble workers on a Slurm cluster: a job array of pilot jobs, each one rubble-worker that
# leases runs from a rubble-server until the queue is drained (docs/cluster.md).
#
#   export RUBBLE_SERVER=head.example.org:50051             # the server's HOST:PORT (required)
#   export RUBBLE_WORKER_TOKEN_FILE=$HOME/.rubble/worker.token  # the worker token, readable on the nodes
#   export RUBBLE_TLS_CA=$HOME/.rubble/ca.pem               # the server's certificate or its CA (TLS)
#   sbatch --array=1-20%8 --cpus-per-task=4 --time=12:00:00 deploy/slurm/rubble-workers.sbatch
#
# Options (sbatch's own flags on its command line win over the #SBATCH lines below):
#   --array=1-N%K       N pilot jobs, at most K of them running at once (default 1-4%4). A pilot
#                       that finds the queue drained exits within seconds, so N may be generous.
#   --cpus-per-task=T   cores per worker; the worker runs the engine with T threads
#                       (--threads $SLURM_CPUS_PER_TASK). One run at a time per worker.
#   --time=...          wall time of each pilot; make it several runs long.
#   --signal=B:TERM@S   set below: S seconds before the wall-time limit Slurm sends SIGTERM to
#                       this script, which *is* the worker (exec), so the worker stops its run and
#                       releases the lease: the run is back in the queue at once, no attempt
#                       counted, instead of waiting for the lease to expire after the kill.
#                       The signal may come up to a minute early (Slurm's event resolution).
#   --output=FILE       the worker's log (default rubble-worker-<array job>_<task>.log in the
#                       directory sbatch was run in).
# Environment (exported to the job by sbatch's default --export=ALL; with a site default of
# --export=NONE pass --export=ALL or name the variables):
#   RUBBLE_SERVER             server address HOST:PORT (required)
#   RUBBLE_WORKER_TOKEN_FILE  file holding the worker token (when the server has tokens)
#   RUBBLE_TLS_CA             PEM root certificates: connect with TLS (required off loopback)
#   RUBBLE_WORKER_BIN         the rubble-worker binary (default: rubble-worker on PATH)
# Arguments after the script's name go to rubble-worker, e.g. `... rubble-workers.sbatch
# --poll-seconds 10 --work-dir /scratch/$USER` (see rubble-worker --help).
#
# Exit status: the worker's (docs/client.md): 0 drained or stopped by a signal, 2 invalid
# input, 4 refused by the server (token), 5 server unreachable for --give-up-seconds (300 s).
#
#SBATCH --job-name=rubble-worker
#SBATCH --array=1-4%4
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
#SBATCH --time=04:00:00
#SBATCH --signal=B:TERM@300
#SBATCH --output=rubble-worker-%A_%a.log
set -euo pipefail

worker="${RUBBLE_WORKER_BIN:-rubble-worker}"
if [ -z "${RUBBLE_SERVER:-}" ]; then
  echo "rubble-workers.sbatch: set RUBBLE_SERVER=HOST:PORT (the rubble-server) before sbatch" >&2
  exit 2
fi
if [ -n "${RUBBLE_WORKER_TOKEN_FILE:-}" ] && [ ! -r "$RUBBLE_WORKER_TOKEN_FILE" ]; then
  echo "rubble-workers.sbatch: cannot read RUBBLE_WORKER_TOKEN_FILE=$RUBBLE_WORKER_TOKEN_FILE on $(hostname)" >&2
  exit 2
fi
if ! command -v "$worker" >/dev/null 2>&1; then
  echo "rubble-workers.sbatch: no rubble-worker binary '$worker' on $(hostname) (set RUBBLE_WORKER_BIN)" >&2
  exit 2
fi

job="${SLURM_ARRAY_JOB_ID:-${SLURM_JOB_ID:-local}}"
task="${SLURM_ARRAY_TASK_ID:-0}"
threads="${SLURM_CPUS_PER_TASK:-1}"
name="slurm-${job}_${task}@$(hostname -s)"
echo "rubble-workers.sbatch: worker $name, $threads thread(s), server $RUBBLE_SERVER, job ${SLURM_JOB_ID:-?}" >&2

# exec: the worker replaces this shell, so the --signal=B: warning reaches it, not a shell.
exec "$worker" --server "$RUBBLE_SERVER" --threads "$threads" --until-drained --name "$name" "$@"
