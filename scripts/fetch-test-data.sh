#!/bin/sh
# Fetches test data nobody here wrote, for tests/real_files.rs:
#   - Debian packages mricron-data (ch2.nii.gz, .lut files) and insighttoolkit5-examples
#     (MetaImage, NIfTI): installed with apt-get (needs root), found under /usr/share.
#   - stardist's img3d.tif (57x61x31 u16 TIFF stack) from PyPI, unpacked into
#     tests/data/stardist/ (gitignored).
# Usage: scripts/fetch-test-data.sh [--no-apt]
set -eu
cd "$(dirname "$0")/.."
if [ "${1:-}" != "--no-apt" ]; then
    if ! dpkg -s mricron-data insighttoolkit5-examples >/dev/null 2>&1; then
        apt-get update
        apt-get install -y --no-install-recommends mricron-data insighttoolkit5-examples
    fi
fi
out=tests/data/stardist
if [ ! -f "$out/img3d.tif" ]; then
    tmp=$(mktemp -d)
    python3 -m pip download --no-deps --only-binary=:all: --python-version 3.11 \
        --platform manylinux_2_28_x86_64 --dest "$tmp" stardist==0.9.2
    mkdir -p "$out"
    python3 - "$tmp" "$out" <<'PY'
import sys, zipfile, glob
whl = glob.glob(sys.argv[1] + "/stardist-*.whl")[0]
with zipfile.ZipFile(whl) as z:
    for name in ("img3d.tif", "mask3d.tif"):
        with open(sys.argv[2] + "/" + name, "wb") as f:
            f.write(z.read("stardist/data/images/" + name))
PY
    rm -rf "$tmp"
fi
# The tests assert values computed from exactly this file.
echo "f5626d500c7a738cd321698f43df36e2ac149d98456579c5cbcf8af48c7253e8  $out/img3d.tif" | sha256sum -c -
ls -l "$out"
# OME-Zarr interop fixtures (tests/zarr_interop.rs): written by PyPI `zarr` and `ome-zarr`
# (pinned) from a venv under the user's cache directory, into tests/data/zarr/.
zarr_out=tests/data/zarr
zarr_pins="zarr==3.1.6 ome-zarr==0.18.0 numcodecs==0.16.6 numpy==2.4.6"
if [ ! -f "$zarr_out/VERSION" ] || [ scripts/make-zarr-fixtures.py -nt "$zarr_out/VERSION" ]; then
    venv="${XDG_CACHE_HOME:-$HOME/.cache}/sparsevol/zarr-venv"
    if ! "$venv/bin/python" -c "import sys, zarr, ome_zarr; sys.exit(zarr.__version__ != '3.1.6')" \
        >/dev/null 2>&1; then
        python3 -m venv "$venv"
        "$venv/bin/python" -m pip install --quiet $zarr_pins
    fi
    "$venv/bin/python" scripts/make-zarr-fixtures.py "$zarr_out"
fi
