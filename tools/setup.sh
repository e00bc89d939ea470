#!/usr/bin/env bash
# Set up obik-vision on a Debian machine: system libraries the wheels need, a virtual
# environment in .venv, and the package installed into it (editable, with test tools).
# Idempotent: when everything is in place it checks and returns in about a second.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv="$root/.venv"

# Open3D's wheel links libusb; MuJoCo renders headless on the CPU through EGL with Mesa.
debs=(libusb-1.0-0 libegl1 libegl-mesa0 libgl1-mesa-dri)
missing=()
for p in "${debs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}" >&2
  sudo=""
  [ "$(id -u)" = 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

if [ ! -x "$venv/bin/python" ]; then
  py=$(command -v python3.11 || command -v python3)
  "$py" -c 'import sys; sys.exit(sys.version_info < (3, 11))' || {
    echo "setup: error: Python 3.11 or newer is needed, found $("$py" --version)" >&2
    exit 1
  }
  echo "setup: creating $venv" >&2
  "$py" -m venv "$venv"
fi

# Reinstall only when the package's requirements changed.
stamp="$venv/.obik-setup"
want=$(cat "$root/pyproject.toml" "$root/tools/constraints.txt" "$root/tools/setup.sh" | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "setup: installing obik-vision and its dependencies into $venv" >&2
  "$venv/bin/python" -m pip install -q --disable-pip-version-check --upgrade pip
  "$venv/bin/python" -m pip install -q --disable-pip-version-check -c "$root/tools/constraints.txt" -e "$root[dev]"
  # librealsense's reader, the tests' oracle for our bag alignment: where a wheel exists
  "$venv/bin/python" -m pip install -q --disable-pip-version-check -c "$root/tools/constraints.txt" -e "$root[realsense]" ||
    echo "setup: pyrealsense2 has no wheel for this machine: the alignment oracle tests will skip" >&2
  echo "$want" >"$stamp"
fi
