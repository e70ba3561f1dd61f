#!/bin/bash
# A private single-node Slurm cluster on loopback (slurmctld, slurmd and munged from Debian), for CI and for
# trying deploy/slurm/train.sbatch on one machine. Everything lives in DIR: config, keys, state, logs; nothing
# in /etc is touched and the machine's own Slurm or munge (if any) are left alone. Needs root (slurmd starts
# job steps as the submitting user).
#
#   deploy/slurm/local-cluster.sh start DIR [CPUS]   prints "export SLURM_CONF=DIR/slurm.conf"
#   deploy/slurm/local-cluster.sh stop DIR           stops the three daemons and waits until they are gone
#
# CPUS defaults to this machine's cores; jobs with more tasks than CPUs need sbatch --overcommit.
set -euo pipefail

usage() { echo "usage: $0 start DIR [CPUS] | stop DIR" >&2; exit 2; }
[[ $# -ge 2 ]] || usage
cmd=$1
dir=$(realpath -m "$2")

# Pid files of the three daemons.
pids=("$dir/slurmd.pid" "$dir/slurmctld.pid" "$dir/munged.pid")

# True until `pid` is gone altogether (reaped: the daemons' parent is init).
running() { [[ -d /proc/$1 ]]; }

stop() {
  # All at once: each takes a second or two to wind down. Returns once every one is gone; SIGKILL only for one
  # still there after 30 s (a hang guard).
  local running=()
  for f in "${pids[@]}"; do
    [[ -s $f ]] || continue
    pid=$(cat "$f")
    kill "$pid" 2>/dev/null && running+=("$pid")
    rm -f "$f"
  done
  for pid in "${running[@]}"; do
    for _ in $(seq 600); do running "$pid" || break; sleep 0.05; done
    if running "$pid"; then
      kill -9 "$pid" 2>/dev/null || true
      for _ in $(seq 600); do running "$pid" || break; sleep 0.05; done
    fi
  done
}

# A TCP port nobody listens on at 127.0.0.1, picked at random so that parallel clusters do not collide.
free_port() {
  local p
  while :; do
    p=$((30000 + RANDOM % 30000))
    (exec 3<>"/dev/tcp/127.0.0.1/$p") 2>/dev/null || { echo "$p"; return; }
  done
}

start() {
  local cpus=${1:-$(nproc)}
  [[ $(id -u) -eq 0 ]] || { echo "$0: must run as root (slurmd launches job steps as the submitting user)" >&2; exit 2; }
  for b in munged slurmctld slurmd sbatch; do
    command -v "$b" >/dev/null || { echo "$0: $b not found (make deps installs Slurm and munge)" >&2; exit 2; }
  done
  stop
  mkdir -p "$dir"/{state,spool,munge}
  chmod 700 "$dir/munge"
  [[ -s $dir/munge/munge.key ]] || dd if=/dev/urandom of="$dir/munge/munge.key" bs=1024 count=1 status=none
  chmod 400 "$dir/munge/munge.key"
  munged --force --key-file="$dir/munge/munge.key" --socket="$dir/munge/munge.socket" \
    --pid-file="$dir/munged.pid" --log-file="$dir/munged.log" --seed-file="$dir/munge/munged.seed"
  local ctld_port slurmd_port
  ctld_port=$(free_port)
  while slurmd_port=$(free_port); [[ $slurmd_port == "$ctld_port" ]]; do :; done
  cat >"$dir/slurm.conf" <<CONF
# Written by deploy/slurm/local-cluster.sh: one node on loopback, state and logs in $dir.
ClusterName=zerog
SlurmctldHost=localhost(127.0.0.1)
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
AuthType=auth/munge
AuthInfo=socket=$dir/munge/munge.socket
CredType=cred/munge
SlurmUser=root
SlurmdUser=root
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SchedulerType=sched/builtin
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
MpiDefault=none
ReturnToService=2
SlurmdTimeout=30
NodeName=zerog-node NodeAddr=127.0.0.1 NodeHostname=localhost CPUs=$cpus State=UNKNOWN
PartitionName=zerog Nodes=zerog-node Default=YES MaxTime=INFINITE State=UP
CONF
  export SLURM_CONF=$dir/slurm.conf
  slurmctld
  slurmd -N zerog-node
  # Ready when the node takes jobs (2 minutes: a hang guard, the node is up in a second when the machine is idle).
  for _ in $(seq 2400); do
    if sinfo -h -o %t 2>/dev/null | grep -qE '^(idle|mix|alloc)'; then
      echo "export SLURM_CONF=$dir/slurm.conf"
      return 0
    fi
    sleep 0.05
  done
  echo "$0: the node did not come up within 2 minutes; logs: $dir/slurmctld.log $dir/slurmd.log" >&2
  tail -5 "$dir/slurmctld.log" "$dir/slurmd.log" >&2 || true
  stop
  exit 1
}

case $cmd in
  start) shift 2; start "$@" ;;
  stop) stop ;;
  *) usage ;;
esac
