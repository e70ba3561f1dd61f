#!/usr/bin/env bash
# Installs the Debian 12 packages zerog builds and runs with. Called by the Makefile before
# every build; does nothing when all are present. Needs root to install; otherwise prints the command.
#   deploy/install-deps.sh [fuzz]     fuzz: also clang and its runtimes (libFuzzer, ASan, UBSan) for make fuzz
# Also installs the one npm package the tests check zerog against (onnxruntime-node, tests/peers/package.json,
# pinned by its package-lock.json) into tests/peers/node_modules.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)

# The npm package, once the Debian packages (nodejs, npm) are there. --ignore-scripts: its binaries come inside the
# package; the install script would only fetch GPU builds.
node_peers() {
  [[ -d $root/tests/peers/node_modules/onnxruntime-node ]] && return 0
  echo "zerog: installing onnxruntime-node into tests/peers/node_modules (npm)" >&2
  npm ci --prefix "$root/tests/peers" --ignore-scripts --no-audit --no-fund --loglevel=error >&2 ||
    { echo "zerog: npm ci in tests/peers failed: the ONNX tests need onnxruntime-node" >&2; exit 1; }
}

packages=(
  build-essential cmake pkg-config
  libeigen3-dev
  libzmq3-dev cppzmq-dev python3-zmq python3-numpy python3-scipy
  libprotobuf-dev protobuf-compiler
  libceres-dev
  cyclonedds-dev cyclonedds-tools libssl-dev openssl
  iproute2  # ip netns and veth pairs: the DdsNetwork tests' multicast link
  libgtest-dev libgmock-dev libbenchmark-dev
  gnuplot-nox
  libonnx-dev python3-onnx nodejs
  slurmctld slurmd slurm-client munge
)
# Debian's nodejs comes without npm; a Node.js that brings its own npm needs no second one.
command -v npm >/dev/null 2>&1 || packages+=(npm)
if [[ ${1:-} == fuzz ]]; then
  packages+=(clang libclang-rt-14-dev)
fi

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]} == 0)); then
  node_peers
  exit 0
fi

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
node_peers
