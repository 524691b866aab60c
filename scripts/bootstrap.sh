#!/usr/bin/env bash
# Sets a fresh Debian/Ubuntu machine up for torchrl-pp, idempotently, then runs one job.
#
#   bash scripts/bootstrap.sh main    # install, then train + evaluate the quickstart recipe
#   bash scripts/bootstrap.sh test    # install, then run the whole test suite
#   bash scripts/bootstrap.sh setup   # install only
#
# What it does, each step skipped when already done:
#   1. system packages: a Vulkan loader and, when SAPIEN finds no Vulkan device (no GPU),
#      Mesa's lavapipe CPU driver from bookworm-backports (Debian 12's Mesa 22.3 lacks
#      VK_KHR_external_semaphore_fd, which SAPIEN needs);
#   2. a virtual environment in .venv (override with TORCHRL_PP_VENV);
#   3. torch pinned to a CPU wheel, then this package with its test extras;
#   4. makes sure the headless OpenCV build owns the `cv2` module (sapien pulls opencv-python).
set -euo pipefail
cd "$(dirname "$0")/.."
JOB="${1:-setup}"; shift || true
VENV="${TORCHRL_PP_VENV:-.venv}"
PY="${PYTHON:-python3}"
say() { printf '\033[1m[bootstrap]\033[0m %s\n' "$*"; }
SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"

# 1. system packages ---------------------------------------------------------------------
have_gpu() { command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; }
lavapipe_ok() { ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1 \
  && dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | grep -qvE '^22\.'; }
if have_gpu; then
  say "NVIDIA GPU found: SAPIEN renders on it, skipping the Mesa lavapipe step"
elif lavapipe_ok; then
  say "Mesa lavapipe (CPU Vulkan) already installed"
elif command -v apt-get >/dev/null 2>&1; then
  . /etc/os-release
  say "installing Mesa lavapipe (CPU Vulkan driver) from ${VERSION_CODENAME}-backports"
  if [ "${ID:-}" = debian ] && ! grep -rqs "${VERSION_CODENAME}-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
    echo "deb http://deb.debian.org/debian ${VERSION_CODENAME}-backports main" | $SUDO tee /etc/apt/sources.list.d/backports.list >/dev/null
  fi
  $SUDO apt-get update -qq
  if [ "${ID:-}" = debian ]; then
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq -t "${VERSION_CODENAME}-backports" mesa-vulkan-drivers libvulkan1 >/dev/null
  else
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
  fi
else
  say "no apt-get: install a Vulkan driver yourself (Mesa >= 23 lavapipe, or a GPU driver)"
fi

# 2. virtual environment -------------------------------------------------------------------
if [ ! -x "$VENV/bin/python" ]; then
  say "creating the virtual environment $VENV"
  "$PY" -m venv "$VENV"
fi
VPY="$VENV/bin/python"

# 3. python packages -----------------------------------------------------------------------
EXTRAS=""; [ "$JOB" = test ] && EXTRAS="[test]"   # the test job adds pytest (with xdist), trimesh and Ray
STAMP="$VENV/.torchrl_pp_installed${EXTRAS:+_test}"
if [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ]; then
  say "installing torch (CPU wheel), then torchrl-pp${EXTRAS} with its dependencies"
  "$VPY" -m pip install -q --upgrade pip
  # A bare `torch` requirement may pull a multi-GB CUDA build: pin the CPU wheel first.
  # Set TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu where PyPI serves CUDA builds.
  "$VPY" -m pip install -q "torch==2.13.0" ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"}
  "$VPY" -m pip install -q -e ".${EXTRAS}"
  # 4. sapien depends on opencv-python, which ships the same cv2 module as the headless
  # build: remove it, then reinstall the headless wheel so that it owns every cv2 file.
  "$VPY" -m pip uninstall -q -y opencv-python >/dev/null 2>&1 || true
  "$VPY" -m pip install -q --force-reinstall --no-deps opencv-python-headless
  touch "$STAMP"
else
  say "python packages already installed in $VENV"
fi
if "$VPY" -m pip show -q opencv-python >/dev/null 2>&1; then
  say "warning: opencv-python (with GUI) is installed next to the headless build"
fi
"$VPY" -c "import cv2, torchrl_pp; cv2.imencode('.png', __import__('numpy').zeros((2, 2), 'uint8'))" \
  || { echo "bootstrap.sh: the installed packages do not import; rerun with a fresh $VENV" >&2; exit 1; }

case "$JOB" in
  setup) say "setup done; activate with: source $VENV/bin/activate" ;;
  main)  say "running the main job: torchrl-pp train quickstart (SAPIEN on the CPU, wandb offline)"
         exec "$VENV/bin/torchrl-pp" train quickstart "$@" ;;
  test)  # one pytest worker per core, at most 4 and one per 3 GiB of free memory: a worker holds torch,
         # SAPIEN and a renderer, and its collector tests start training runs with worker processes of their
         # own (3.25 GiB RSS summed over that process tree at its peak, measured on the 2-core CPU machine)
         WORKERS="$(nproc 2>/dev/null || echo 1)"; [ "$WORKERS" -gt 4 ] && WORKERS=4
         MEM_KB="$(awk '/^MemAvailable:/ {print $2}' /proc/meminfo 2>/dev/null || true)"
         if [ -n "$MEM_KB" ]; then BY_MEM=$(( MEM_KB / 3145728 )); [ "$BY_MEM" -lt 1 ] && BY_MEM=1
                                   [ "$WORKERS" -gt "$BY_MEM" ] && WORKERS=$BY_MEM; fi
         WORKERS="${TORCHRL_PP_TEST_WORKERS:-$WORKERS}"
         # the cores shared out among the workers: torch's default of one thread per core in every worker (and in
         # the training runs the tests start) oversubscribes them, several times slower on 2 busy cores
         CORES="$(nproc 2>/dev/null || echo 1)"; THREADS=$(( CORES / WORKERS )); [ "$THREADS" -lt 1 ] && THREADS=1
         export OMP_NUM_THREADS="${OMP_NUM_THREADS:-$THREADS}" MKL_NUM_THREADS="${MKL_NUM_THREADS:-$THREADS}"
         say "running the test suite in $WORKERS pytest worker processes of $OMP_NUM_THREADS torch thread(s) each (TORCHRL_PP_TEST_WORKERS=N to change)"
         # worksteal: a worker that runs out of tests takes some of another's queue (the slow ones run to the end)
         exec "$VPY" -m pytest -q -n "$WORKERS" --dist worksteal tests "$@" ;;
  *) echo "bootstrap.sh: unknown job '$JOB': use one of setup, main, test" >&2; exit 2 ;;
esac
