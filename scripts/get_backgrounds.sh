#!/usr/bin/env bash
# Fetches real photographs for the synthetic training scenes from Debian's wallpaper packages
# (downloaded with apt, unpacked into a cache folder, never installed) and cuts them into the
# background bank that `mirefine synth --backgrounds` reads. Never uses the test frames.
#
#   bash scripts/get_backgrounds.sh [OUT.npz]        (default: data/backgrounds.npz)
set -euo pipefail
OUT=${1:-data/backgrounds.npz}
CACHE=${MIREFINE_CACHE:-$HOME/.cache/mirefine}/backgrounds
PY=${PY:-.venv/bin/python}
PACKAGES="plasma-workspace-wallpapers mate-backgrounds ukui-wallpapers gnome-backgrounds"
mkdir -p "$CACHE/deb" "$CACHE/images"
if [ -z "$(ls -A "$CACHE/images")" ]; then
  ( cd "$CACHE/deb" && apt-get download $PACKAGES )
  for deb in "$CACHE"/deb/*.deb; do dpkg-deb -x "$deb" "$CACHE/images"; done
fi
mkdir -p "$(dirname "$OUT")"
"$PY" -m mirefine.cli backgrounds --images "$CACHE/images/usr/share" -o "$OUT" --overwrite
