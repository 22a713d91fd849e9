#!/usr/bin/env bash
# Builds (once) and installs Google Research Football (gfootball) into a virtualenv.
#
# gfootball 2.10.2 ships only a source distribution whose C++ engine takes minutes
# to compile, and its build script imports psutil from the building python, so a
# plain `pip install gfootball` (build isolation) fails. This script:
#   1. installs the Debian build packages (with --apt; needs root),
#   2. builds the wheel in a throwaway build venv, unless the wheel cache already
#      holds one (the cache lives outside the repo, so a fresh clone on the same
#      machine reuses it and a fresh machine rebuilds it),
#   3. installs this package's `football` extra from that cache into the venv.
#
# Usage: scripts/football_wheel.sh [--apt] [--build-only]
# Env: VENV (default .venv), FOOTBALL_WHEEL_CACHE (default
#      $HOME/.cache/rsp_rllib/wheels), PY (python for the build venv, default
#      $VENV/bin/python so the wheel matches the venv's interpreter).
set -euo pipefail
cd "$(dirname "$0")/.."

GFOOTBALL_VERSION=2.10.2
VENV=${VENV:-.venv}
CACHE=${FOOTBALL_WHEEL_CACHE:-$HOME/.cache/rsp_rllib/wheels}
PY=${PY:-$VENV/bin/python}
APT_PACKAGES="cmake build-essential libgl1-mesa-dev libegl-dev libsdl2-dev \
libsdl2-image-dev libsdl2-ttf-dev libsdl2-gfx-dev libboost-thread-dev \
libboost-system-dev libboost-filesystem-dev libboost-python-dev"

apt=0
build_only=0
for arg in "$@"; do
  case "$arg" in
    --apt) apt=1 ;;
    --build-only) build_only=1 ;;
    *) echo "unknown argument '$arg'; expected --apt and/or --build-only" >&2; exit 2 ;;
  esac
done

stamp() { date +%s; }

if [ "$apt" = 1 ]; then
  t0=$(stamp)
  # The run-time libraries (boost, SDL2, GL) come with the -dev packages.
  apt-get update -q
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $APT_PACKAGES
  echo "football: apt packages took $(( $(stamp) - t0 )) s"
fi

if [ ! -x "$PY" ]; then
  echo "python '$PY' not found: run 'make install' first or set PY" >&2
  exit 1
fi
pytag=$("$PY" -c 'import sys; print(f"cp{sys.version_info[0]}{sys.version_info[1]}")')
mkdir -p "$CACHE"
wheel=$(ls "$CACHE"/gfootball-"$GFOOTBALL_VERSION"-"$pytag"-*.whl 2>/dev/null | head -n1 || true)
if [ -z "$wheel" ]; then
  t0=$(stamp)
  build_venv="$CACHE/../football-build-venv-$pytag"
  "$PY" -m venv --clear "$build_venv"
  "$build_venv/bin/pip" install -q -U pip setuptools wheel psutil
  # --no-build-isolation: the build imports psutil from the python on PATH.
  PATH="$build_venv/bin:$PATH" "$build_venv/bin/pip" wheel -q --no-build-isolation \
    --no-deps "gfootball==$GFOOTBALL_VERSION" -w "$CACHE"
  rm -rf "$build_venv"
  wheel=$(ls "$CACHE"/gfootball-"$GFOOTBALL_VERSION"-"$pytag"-*.whl | head -n1)
  echo "football: built $(basename "$wheel") in $(( $(stamp) - t0 )) s"
else
  echo "football: using cached $(basename "$wheel")"
fi

if [ "$build_only" = 0 ]; then
  t0=$(stamp)
  "$VENV/bin/pip" install -q --find-links "$CACHE" -e ".[football]"
  echo "football: installed the football extra in $(( $(stamp) - t0 )) s"
fi
