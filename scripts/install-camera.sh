#!/usr/bin/env bash
# Installs Aravis (the GenICam camera library: its tools, with the arv-fake-gv-camera-0.8 GigE Vision simulator, and
# its GObject typelib) and what building PyGObject needs (libgirepository1.0-dev, libcairo2-dev, pkg-config) from
# Debian's packages when missing. As root with apt-get they are installed; otherwise what is missing is only
# reported, since tests/test_camera_aravis.py then skips with that reason. PyGObject itself is a pip package:
# pip install "pygobject<3.51" (3.51 and later need girepository-2.0, which Debian bookworm lacks).
set -euo pipefail
packages=(aravis-tools gir1.2-aravis-0.8 libgirepository1.0-dev libcairo2-dev pkg-config)
typelib=/usr/lib/x86_64-linux-gnu/girepository-1.0/Aravis-0.8.typelib
missing=()
if ! command -v arv-fake-gv-camera-0.8 >/dev/null; then
  missing+=(aravis-tools)
fi
if [ ! -f "$typelib" ] && ! dpkg -s gir1.2-aravis-0.8 >/dev/null 2>&1; then
  missing+=(gir1.2-aravis-0.8)
fi
for package in libgirepository1.0-dev libcairo2-dev pkg-config; do
  if ! dpkg -s "$package" >/dev/null 2>&1; then
    missing+=("$package")
  fi
done
if [ "${#missing[@]}" -eq 0 ]; then
  exit 0
fi
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null; then
  echo "install-camera: need ${missing[*]} (Debian packages; all of them: ${packages[*]}), then" \
       "pip install \"pygobject<3.51\"; the Aravis camera tests (tests/test_camera_aravis.py) will be skipped" >&2
  exit 0
fi
echo "install-camera: installing ${missing[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq "${missing[@]}" >/dev/null
