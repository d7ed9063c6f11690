#!/usr/bin/env bash
# Fetch Valhalla (for the Meili map-matching baseline) into data/cache/valhalla/.
# Benchmark-only: the project itself never installs or downloads this.
#
# The pyvalhalla wheel is built for CPython >= 3.12 (abi3) only, so pip cannot install it
# into our 3.11 environment; we only download it and bench/meili.py runs the native
# valhalla_build_tiles / valhalla_service executables that it ships.
set -euo pipefail

VERSION=3.9.1
PLATFORM=manylinux_2_28_x86_64
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
dest="$root/data/cache/valhalla/wheel"
mkdir -p "$dest"

if ! ls "$dest"/pyvalhalla-"$VERSION"-*.whl >/dev/null 2>&1; then
    python -m pip download --no-deps --only-binary=:all: \
        --python-version 3.12 --implementation cp --abi abi3 --platform "$PLATFORM" \
        "pyvalhalla==$VERSION" -d "$dest"
fi
# Unpack and check that the binaries start on this machine.
python "$here/meili.py" --prepare
