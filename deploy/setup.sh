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
  # rubble dashboard: its HTTP server (cpp-httplib); the browser its test drives (headless)
  libcpp-httplib-dev chromium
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

# The dashboard's charting library (client/dashboard/package.json, pinned by its
# package-lock.json) from the npm registry into client/dashboard/node_modules, which
# `rubble dashboard` serves: nothing is fetched at run time. Needs Node.js's npm (on the machine;
# Debian's npm package otherwise).
dashboard_modules() {
  local dir
  dir=$(cd "$(dirname "$0")/.." && pwd)/client/dashboard
  if [ -f "$dir/node_modules/chart.js/dist/chart.umd.js" ] && [ "$dir/node_modules/.package-lock.json" -nt "$dir/package-lock.json" ]; then
    return 0
  fi
  if ! command -v npm >/dev/null 2>&1; then
    echo "setup: installing npm (for the dashboard's charting library)"
    $SUDO apt-get -o DPkg::Lock::Timeout=600 install -y -qq --no-install-recommends npm >/dev/null
  fi
  echo "setup: npm ci in $dir"
  (cd "$dir" && npm ci --no-audit --no-fund --loglevel=error >/dev/null)
}

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

if [ ${#missing[@]} -eq 0 ]; then
  echo "setup: all ${#packages[@]} packages present"
  python_path
  dashboard_modules
  exit 0
fi

echo "setup: installing ${#missing[@]} package(s): ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get -o DPkg::Lock::Timeout=600 update -qq
$SUDO apt-get -o DPkg::Lock::Timeout=600 install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
python_path
dashboard_modules
echo "setup: done"
