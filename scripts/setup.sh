#!/usr/bin/env bash
# Create .venv (once) and install pneuseal-mj with its test extra and every optional extra
# (ray; envs: gymnasium; video: imageio-ffmpeg, moviepy) into it, so the test suite exercises them all. Idempotent.
# --viewer: also make sure the system packages that render the Rerun viewer headless in the
# tests are there (Xvfb and Mesa's software Vulkan driver), and those MuJoCo renders with
# (EGL offscreen: videos, rgb_array; GLX under Xvfb: pneuseal view); as root they are installed
# with apt-get, otherwise a missing one is a one-line error naming what to install.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${1:-}" = "--viewer" ]; then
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
# constraints.txt: the exact versions the tests ran with (pyproject.toml has the ranges)
.venv/bin/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e ".[test,ray,envs,video]"
