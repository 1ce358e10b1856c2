#!/bin/sh
# sparsevol against VTK at the same picture (docs/vtk.md): makes a venv with pinned
# numpy + vtk under the user's cache dir, then runs scripts/vtk-compare.py.
# Environment: BIN (sparsevol binary), VTK_SCRIPT (vtk_render.py), VTK_ARGS (extra
# arguments for vtk-compare.py, e.g. "--datasets molecule --rounds 1"), VTK_JSON (where
# the results go; default docs/vtk.json, which this overwrites).
set -eu
here=$(cd "$(dirname "$0")" && pwd)
root=$(dirname "$here")
cache=${XDG_CACHE_HOME:-$HOME/.cache}/sparsevol
venv=$cache/vtk-venv
BIN=${BIN:-$root/target/release/sparsevol}
VTK_SCRIPT=${VTK_SCRIPT:-$root/../shared/peers/vtk/vtk_render.py}
[ -x "$BIN" ] || { echo "vtk-compare: no sparsevol binary at $BIN (cargo build --release, or set BIN)" >&2; exit 1; }
[ -f "$VTK_SCRIPT" ] || { echo "vtk-compare: no vtk_render.py at $VTK_SCRIPT (set VTK_SCRIPT)" >&2; exit 1; }
if ! "$venv/bin/python" -c "import numpy, vtk" 2>/dev/null; then
    mkdir -p "$cache"
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q numpy==2.2.6 vtk==9.4.2
fi
# shellcheck disable=SC2086
exec "$venv/bin/python" "$here/vtk-compare.py" --bin "$BIN" --vtk-script "$VTK_SCRIPT" \
    --json "${VTK_JSON:-$root/docs/vtk.json}" ${VTK_ARGS:-}
