#!/bin/sh
# Runs one reproduction per family of issue 12 against BIN and prints, per case, the
# exit status (124: timed out, >128: killed by a signal) and the first stderr line.
# Usage: scripts/hostile-repro.sh BIN [SCRATCH]. Needs the fixtures of
# tests/fixtures/hostile (python3 tests/fixtures/hostile/make.py writes them).
BIN=${1:?usage: hostile-repro.sh BIN [SCRATCH]}
S=${2:-/tmp/sv-hostile}
F=$(cd "$(dirname "$0")/../tests/fixtures/hostile" && pwd)
mkdir -p "$S"
cd "$S" || exit 1
run() {
    name=$1; shift
    ( ulimit -v 12000000; timeout 30 "$@" >"$S/out.txt" 2>"$S/err.txt" )
    rc=$?
    printf '%-28s rc=%-3s %s\n' "$name" "$rc" "$(head -c 400 "$S/err.txt" | cat -v | tr '\n' ' ' | cut -c1-230)"
}
P="--dataset peak --scale 0.1"
R8="--dims 8,8,8 --type f32"
# 1 panic
run 1-colormap-span "$BIN" stats $P --tf "$F/span.csv"
# 2 failed writes
run 2-raycast-dev-full "$BIN" raycast $P --size 32x32 --out /dev/full
ln -sf /dev/full "$S/full.nrrd"
run 2-convert-dev-full "$BIN" convert $P --out "$S/full.nrrd"
run 2-bench-json-dev-full "$BIN" bench --datasets peak --scale 0.1 --methods full --repeat 1 --json /dev/full
run 2-render-dev-full "$BIN" render $P --size 32x32 --slices 64 --out /dev/full
# 3 memory
run 3-nifti-claims-17gb "$BIN" info --input "$F/claims-17gb.nii"
run 3-imagej-5000000 "$BIN" info --input "$F/imagej-5000000-slices.tif"
# 4 unbounded
run 4-max-extent-2p31 "$BIN" stats --dataset neurons --scale 0.1 --max-extent 2147483648
run 4-slices-u32max "$BIN" stats $P --slices 4294967295
run 4-step-1e-30 "$BIN" raycast $P --size 16x16 --mode standard --step 1e-30
run 4-initial-step-1e-30 "$BIN" raycast $P --size 16x16 --initial-step 1e-30
run 4-lineskip-dev-zero "$BIN" info --input "$F/lineskip-devzero.nhdr"
run 4-budget-mib-2p44 "$BIN" stats $P --budget-mib 17592186044416
run 4-bench-amr-2-0 "$BIN" bench --datasets peak --scale 0.1 --methods amr:2:0 --repeat 1
# 5 FIFOs and pipes
rm -f "$S/fifo.nrrd"; mkfifo "$S/fifo.nrrd"
run 5-named-fifo "$BIN" info --input "$S/fifo.nrrd"
"$BIN" convert $P --out "$S/peak.nrrd" 2>/dev/null
run 5-process-substitution bash -c "'$BIN' info --input <(cat '$S/peak.nrrd')"
# 6 silently wrong
run 6-f32-range-overflow "$BIN" stats --raw "$F/range-overflow-f32.raw" $R8
run 6-nifti-slope-1e38 "$BIN" info --input "$F/slope-1e38.nii"
run 6-nifti-inter-nan "$BIN" info --input "$F/inter-nan.nii"
run 6-nifti-f64-1e300 "$BIN" info --input "$F/f64-1e300.nii"
run 6-spacing-1e18 "$BIN" raycast --raw "$F/constant-2p24-f32.raw" $R8 --spacing 1e18,1,1 --size 16x16
run 6-spacing-1e-30 "$BIN" raycast --raw "$F/constant-2p24-f32.raw" $R8 --spacing 1e-30,1,1 --size 16x16
run 6-camera-focal-point "$BIN" raycast $P --size 16x16 --camera=30,20,1e-8
run 6-f32-subnormal "$BIN" stats --raw "$F/subnormal-f32.raw" $R8
run 6-constant-2p24-render "$BIN" render --raw "$F/constant-2p24-f32.raw" $R8 --size 32x32 --slices 64 --out "$S/c.png"
# 7 unclear messages
run 7-missing-input "$BIN" info --input "$S/does-not-exist.nrrd"
run 7-control-bytes "$BIN" info --input "$F/control-bytes.nrrd"
run 7-missing-datafile "$BIN" info --input "$F/missing-datafile.nhdr"
run 7-tiff-truncated "$BIN" info --input "$F/truncated.tif"
run 7-dir-datafile "$BIN" info --input "$F/dir-datafile.nhdr"
run 7-camera-negative "$BIN" raycast $P --size 16x16 --camera -30,20,1.6
run 7-size-16384 "$BIN" render $P --size 16384x16384 --slices 64 --out "$S/big.png"
run 7-dims-with-input "$BIN" info --input "$S/peak.nrrd" --dims 1,2,3
run 7-kinds-vector-first "$BIN" info --input "$F/kinds-vector-first.nrrd"
rm -f "$S/fifo.nrrd"
