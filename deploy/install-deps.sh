#!/usr/bin/env bash
# Installs the Debian 12 packages zerog builds and runs with. Called by the Makefile before
# every build; does nothing when all are present. Needs root to install; otherwise prints the command.
#   deploy/install-deps.sh [fuzz]     fuzz: also clang and its runtimes (libFuzzer, ASan, UBSan) for make fuzz
set -euo pipefail

packages=(
  build-essential cmake pkg-config
  libeigen3-dev
  libzmq3-dev cppzmq-dev python3-zmq python3-numpy python3-scipy
  libprotobuf-dev protobuf-compiler
  libceres-dev
  cyclonedds-dev cyclonedds-tools libssl-dev openssl
  libgtest-dev libgmock-dev libbenchmark-dev
  gnuplot-nox
  slurmctld slurmd slurm-client munge
)
if [[ ${1:-} == fuzz ]]; then
  packages+=(clang libclang-rt-14-dev)
fi

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
((${#missing[@]} == 0)) && exit 0

cmd="apt-get install -y --no-install-recommends ${missing[*]}"
if [[ $(id -u) -ne 0 ]]; then
  echo "zerog: missing Debian packages: ${missing[*]}" >&2
  echo "zerog: run as root: apt-get update && $cmd" >&2
  exit 1
fi
echo "zerog: installing ${missing[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
# Slurm and munge packages try to start their daemons; the project starts its own on loopback.
printf '#!/bin/sh\nexit 101\n' > /usr/sbin/policy-rc.d && chmod +x /usr/sbin/policy-rc.d
trap 'rm -f /usr/sbin/policy-rc.d' EXIT
$cmd
