#!/usr/bin/env bash
# Installs every Debian package rubble needs (build, tests, benchmarks, figures, the
# Python second client and the Slurm test), then nothing else. Idempotent: a package that is
# already installed is not touched, and when nothing is missing apt is not called at all.
#
#   deploy/setup.sh            install what is missing
#   deploy/setup.sh --check    only report what is missing (exit 1 if anything is)
set -euo pipefail

packages=(
  # toolchain
  build-essential cmake pkg-config git
  # engine
  libeigen3-dev libcgal-dev libgmp-dev libmpfr-dev
  # service
  libgrpc++-dev libgrpc-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler libssl-dev
  libsqlite3-dev sqlite3
  # output
  libhdf5-dev hdf5-tools
  # tests and benchmarks
  libgtest-dev libgmock-dev libbenchmark-dev
  # command line, configuration, logging, JSON
  libcli11-dev libtomlplusplus-dev libfmt-dev libspdlog-dev nlohmann-json3-dev
  # /usr/bin/python3: tests that read our files as a user would, figures, second client.
  # python3-paraview (ParaView 5.11's VTK 9.2) rather than python3-vtk9: Debian's VTK 9.1 build
  # has no XDMF reader, and the two packages conflict.
  python3 python3-h5py python3-matplotlib python3-grpcio python3-protobuf python3-paraview
  python3-numpy
  # the Python package (client/python/rubble): DataFrames
  python3-pandas
  # tests/slurm: a single-node Slurm cluster whose daemons the test starts itself, with all
  # configuration and state in a temporary directory (nothing under /etc is written);
  # systemd-analyze verifies the units of deploy/systemd/
  slurmctld slurmd slurm-client munge systemd
)

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ "${1:-}" = "--check" ]; then
  if [ ${#missing[@]} -eq 0 ]; then echo "setup: all ${#packages[@]} packages present"; exit 0; fi
  echo "setup: missing: ${missing[*]}"; exit 1
fi

# /usr/bin/python3 imports the Python package of this checkout (`import rubble`): a .pth file in
# its site directory naming client/python (rewritten by every set-up, so the last checkout set
# up wins; PYTHONPATH=client/python does the same for one shell).
python_path() {
  local site
  site=$(/usr/bin/python3 -c 'import site; print(site.getsitepackages()[0])' 2>/dev/null) || return 0
  local here
  here=$(cd "$(dirname "$0")/.." && pwd)/client/python
  if { mkdir -p "$site" && echo "$here" > "$site/rubble-client.pth"; } 2>/dev/null; then
    echo "setup: /usr/bin/python3 imports rubble from $here ($site/rubble-client.pth)"
  else
    echo "setup: cannot write $site/rubble-client.pth; use PYTHONPATH=$here"
  fi
}

if [ ${#missing[@]} -eq 0 ]; then
  echo "setup: all ${#packages[@]} packages present"
  python_path
  exit 0
fi

echo "setup: installing ${#missing[@]} package(s): ${missing[*]}"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get -o DPkg::Lock::Timeout=600 update -qq
$SUDO apt-get -o DPkg::Lock::Timeout=600 install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
python_path
echo "setup: done"
