#!/usr/bin/env bash
# Create .venv (once) and install pneuseal-mj with its test extra and every optional extra
# (ray; envs: gymnasium; docs: mkdocs; video: imageio-ffmpeg, moviepy) into it, so the test suite exercises them all. Idempotent,
# and quick when nothing changed: .venv/.setup-stamp holds the hash of pyproject.toml, setup.py,
# constraints.txt, the extras and the venv's Python version of the last install, and a matching
# stamp skips pip. --force: reinstall anyway (e.g. after changing .venv by hand).
# --viewer: also make sure the system packages that render the Rerun viewer headless in the
# tests are there (Mesa's software Vulkan driver), and those MuJoCo renders with (EGL
# offscreen: videos, rgb_array; GLX under Xvfb: pneuseal view); as root they are installed
# with apt-get, otherwise a missing one is a one-line error naming what to install.
set -euo pipefail
cd "$(dirname "$0")/.."
viewer=0 force=0
for arg in "$@"; do
  case "$arg" in
    --viewer) viewer=1 ;;
    --force) force=1 ;;
    *) echo "scripts/setup.sh: unknown option $arg (expected --viewer, --force)" >&2; exit 2 ;;
  esac
done
if [ "$viewer" = 1 ]; then
  need=()
  command -v Xvfb >/dev/null 2>&1 || need+=(xvfb)
  compgen -G "/usr/share/vulkan/icd.d/lvp_icd*.json" >/dev/null || need+=(mesa-vulkan-drivers)
  for pkg in libegl1 libegl-mesa0 libgl1-mesa-dri libglx-mesa0; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "ok installed" || need+=("$pkg")
  done
  if [ ${#need[@]} -gt 0 ]; then
    if [ "$(id -u)" -ne 0 ]; then
      echo "scripts/setup.sh: the viewer tests need the Debian packages ${need[*]}: run 'sudo apt-get install ${need[*]}'" >&2
      exit 1
    fi
    echo "scripts/setup.sh: installing ${need[*]} (for the viewer tests)" >&2
    apt-get update -q >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${need[@]}" >/dev/null
  fi
fi
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
EXTRAS="test,ray,envs,docs,video"
stamp=$( { cat pyproject.toml setup.py constraints.txt; echo "extras=$EXTRAS"; grep '^version' .venv/pyvenv.cfg; } | sha256sum | cut -d' ' -f1)
if [ "$force" = 0 ] && [ -x .venv/bin/pneuseal ] && [ "$(cat .venv/.setup-stamp 2>/dev/null)" = "$stamp" ]; then
  exit 0
fi
rm -f .venv/.setup-stamp
# constraints.txt: the exact versions the tests ran with (pyproject.toml has the ranges)
.venv/bin/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e ".[$EXTRAS]"
echo "$stamp" > .venv/.setup-stamp
