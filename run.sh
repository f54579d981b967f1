#!/usr/bin/env bash
# hrcell set-up and entry points. Each command installs what is missing, then runs.
#   ./run.sh up [hrcell up flags]   bring the default simulated cell up (deploy/cell.sim.yaml)
#   ./run.sh test [pytest flags]    run the test suite
#   ./run.sh hrcell ARGS...         any hrcell subcommand inside the project's environment
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"

VENV=${HRCELL_VENV:-.venv}
PY=${HRCELL_PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3

as_root() { if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi; }

apt_install() {
  # Debian packages, installed only when missing.
  local missing=()
  for pkg in "$@"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
  done
  [ ${#missing[@]} -eq 0 ] && return 0
  echo "[hrcell] apt-get install ${missing[*]}"
  as_root apt-get update -qq
  DEBIAN_FRONTEND=noninteractive as_root apt-get install -y -qq "${missing[@]}"
}

ensure_system() {
  if ! "$PY" -c 'import venv, ensurepip' >/dev/null 2>&1; then
    apt_install python3 python3-venv
    PY=python3
  fi
}

pip_quiet() {
  # pip, without the warnings about package index folders that some machines configure but lack.
  PYTHONWARNINGS=ignore "$VENV/bin/python" -m pip -q "$@" 2>&1 | { grep -v '^WARNING: Location' || true; }
}

ensure_renderer() {
  # SAPIEN renders on the CPU through Mesa >= 23 lavapipe; Debian 12 has it in bookworm-backports,
  # enabled by adding that suite to the Suites line of the existing Debian sources. Without it the twin
  # runs physics and body tracking only, and says so.
  local version codename sources=/etc/apt/sources.list.d/debian.sources
  version=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)
  if [ -n "$version" ] && dpkg --compare-versions "$version" ge 23; then
    return 0
  fi
  codename=$(. /etc/os-release 2>/dev/null && echo "${VERSION_CODENAME:-}")
  if [ "$codename" != bookworm ] || [ ! -f "$sources" ] || ! command -v apt-get >/dev/null 2>&1; then
    echo "[hrcell] no Mesa >= 23 lavapipe here and no Debian 12 sources to get it from: the twin will run without rendering" >&2
    return 0
  fi
  if ! grep -q '^Suites:.*bookworm-backports' "$sources"; then
    echo "[hrcell] enabling bookworm-backports in $sources (for Mesa lavapipe)"
    as_root sed -i '0,/^Suites: *bookworm\( \|$\)/s//Suites: bookworm bookworm-backports\1/' "$sources"
  fi
  echo "[hrcell] apt-get install mesa-vulkan-drivers from bookworm-backports (CPU rendering)"
  if ! { as_root apt-get update -qq &&
    DEBIAN_FRONTEND=noninteractive as_root apt-get install -y -qq -t bookworm-backports \
      mesa-vulkan-drivers libvulkan1 libegl1 libgl1 >/dev/null; }; then
    echo "[hrcell] could not install Mesa lavapipe: the twin will run without rendering" >&2
  fi
}

no_deps_pins() {
  # The [tool.hrcell] no-deps list of pyproject.toml: packages installed without their dependencies.
  "$VENV/bin/python" - <<'PY'
import tomllib
with open("pyproject.toml", "rb") as f:
    print(" ".join(tomllib.load(f)["tool"]["hrcell"]["no-deps"]))
PY
}

ensure_venv() {
  local extras=$1 stamp="$VENV/.hrcell-$1.stamp" digest
  digest=$(cat pyproject.toml run.sh | sha256sum | cut -d' ' -f1)
  # The test environment holds everything the run environment does.
  for done in "$stamp" "$VENV/.hrcell-test.stamp"; do
    if [ -x "$VENV/bin/python" ] && [ -f "$done" ] && [ "$(cat "$done")" = "$digest" ]; then
      return 0
    fi
  done
  ensure_system
  [ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
  echo "[hrcell] installing Python packages into $VENV (once; later runs skip this)"
  pip_quiet install --upgrade pip
  pip_quiet install -e ".[$extras]"
  # shellcheck disable=SC2046
  pip_quiet install --no-deps $(no_deps_pins)
  # opencv-python must never shadow the headless build.
  if "$VENV/bin/python" -m pip show -q opencv-python >/dev/null 2>&1; then
    pip_quiet uninstall -y opencv-python
    pip_quiet install --force-reinstall --no-deps "$(grep -o 'opencv-python-headless==[^"]*' pyproject.toml)"
  fi
  # The planner's IK and the capsule distances compile once (numba caches them beside their sources),
  # not in the first service start.
  echo "[hrcell] compiling the planner's IK and the capsule distances (once)"
  "$VENV/bin/python" -m services.planner.ik_compiled
  "$VENV/bin/python" -m common.geometry
  echo "$digest" > "$stamp"
}

cmd=${1:-up}
[ $# -gt 0 ] && shift
case "$cmd" in
  up)
    ensure_renderer
    ensure_venv run
    exec "$VENV/bin/hrcell" up deploy/cell.sim.yaml "$@"
    ;;
  test)
    ensure_renderer
    ensure_venv test
    exec "$VENV/bin/python" -m pytest "$@"
    ;;
  hrcell)
    ensure_renderer  # the camera, perception and pipeline commands render
    ensure_venv test
    exec "$VENV/bin/hrcell" "$@"
    ;;
  *)
    echo "usage: ./run.sh up|test|hrcell [ARGS...]" >&2
    exit 2
    ;;
esac
