#!/usr/bin/env python3
"""sparsevol against VTK 9 at the same picture (docs/vtk.md).

For each built-in data set: export it (`sparsevol convert` → NRRD, raw samples cut
out of it), write its default colormap as a `value,r,g,b,a` CSV, then render it with
VTK's fixed-point CPU ray caster, VTK's GPU ray caster (on whatever OpenGL the machine
has) and `sparsevol render`, all at the same size, camera and sample distance, with
the same CSV. Runs are interleaved (fixed, gpu, sparsevol, fixed, gpu, sparsevol, ...)
so that load from other processes hits all three alike; each run reports the median
of its timed frames, and the table quotes the median over the rounds. The first
frame's PNGs are compared pairwise (PSNR over RGB, SSIM on luma, the definitions of
src/core/metrics.rs) so "same picture" is measured, not assumed.

Needs numpy and vtk: `make vtk-compare` runs this in a venv under the cache dir.

    vtk-compare.py --bin target/release/sparsevol --vtk-script PATH/vtk_render.py \
        --datasets neurons,vessels,molecule,brain --scale 1 --frames 5 --rounds 3 \
        --work /var/tmp/sv-vtk-compare --json docs/vtk.json
"""
import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

import numpy as np

# The data sets' default colormaps, copied from `default_colormap` in
# src/core/datasets.rs (value in data units, straight RGB, alpha per voxel spacing —
# the same meaning as VTK's scalar opacity unit distance of one voxel). Both renderers
# get this very CSV (`sparsevol render --tf`), so a drift from datasets.rs changes the
# picture of both alike; `check_colormap` below also renders sparsevol once with its
# own default colormap and records (and warns) whether the two pictures are identical.
BRAIN_CUT = 130.0
COLORMAPS = {
    "neurons": [(0, 0, 0, 0, 0), (36, .05, .3, .1, 0), (70, .2, .8, .35, .25),
                (140, .6, 1, .4, .6), (255, 1, 1, .8, .95)],
    "vessels": [(0, 0, 0, 0, 0), (40, .4, 0, 0, 0), (90, .7, .1, .05, .2),
                (170, 1, .45, .15, .6), (255, 1, .95, .8, .9)],
    "molecule": [(0, 0, 0, 0, 0), (50, .3, .3, .3, 0), (90, .45, .8, .45, .15),
                 (140, .25, .4, 1, .25), (190, 1, .2, .15, .35), (240, 1, .9, .2, .5),
                 (255, 1, .9, .2, .5)],
    "brain": [(0, 0, 0, 0, 0), (BRAIN_CUT, .5, .2, .6, 0), (BRAIN_CUT + 40, .9, .4, .5, .06),
              (200, 1, .75, .4, .2), (255, 1, 1, .85, .4)],
}


def log(msg):
    print(msg, file=sys.stderr, flush=True)


def run_json(cmd, env=None, timeout=1800):
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise SystemExit("failed (%d): %s\n%s" % (p.returncode, " ".join(cmd), p.stderr[-2000:]))
    out = p.stdout.strip()
    # vtk_render.py prints one JSON line; sparsevol --json one (pretty) object.
    start = out.find("{")
    return json.loads(out[start:]), wall


def read_png(path):
    from vtkmodules.vtkIOImage import vtkPNGReader
    from vtkmodules.util.numpy_support import vtk_to_numpy
    r = vtkPNGReader()
    r.SetFileName(path)
    r.Update()
    img = r.GetOutput()
    w, h, _ = img.GetDimensions()
    a = vtk_to_numpy(img.GetPointData().GetScalars()).reshape(h, w, -1)
    # VTK's image origin is the bottom row; flip to the file's top-first order.
    return a[::-1, :, :3].astype(np.float64)


def psnr(a, b):
    """PSNR in dB over RGB, peak 255; None (JSON null) for identical images."""
    mse = float(np.mean((a - b) ** 2))
    return None if mse == 0 else round(float(10 * np.log10(255.0 ** 2 / mse)), 2)


def ssim(a, b):
    """src/core/metrics.rs's SSIM: luma, 11x11 Gaussian σ 1.5, renormalised borders."""
    wts = np.array([0.299, 0.587, 0.114])
    x, y = a @ wts, b @ wts
    k = np.exp(-np.arange(-5, 6) ** 2 / (2 * 1.5 ** 2))

    def blur(img):
        def conv(m, axis):
            return np.apply_along_axis(lambda v: np.convolve(v, k, mode="same"), axis, m)
        ones = conv(conv(np.ones_like(img), 1), 0)
        return conv(conv(img, 1), 0) / ones

    mx, my = blur(x), blur(y)
    vx = np.maximum(blur(x * x) - mx * mx, 0)
    vy = np.maximum(blur(y * y) - my * my, 0)
    cov = blur(x * y) - mx * my
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    s = ((2 * mx * my + c1) * (2 * cov + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    return float(s.mean())


def export(bin_, name, scale, work):
    """The data set as a headerless raw file (x fastest, u8) and its dims."""
    raw = os.path.join(work, "%s-%g.raw" % (name, scale))
    nrrd = raw[:-4] + ".nrrd"
    dims_file = raw + ".dims"
    if not (os.path.exists(raw) and os.path.exists(dims_file)):
        subprocess.run([bin_, "convert", "--dataset", name, "--scale", str(scale),
                        "--out", nrrd], check=True, capture_output=True)
        with open(nrrd, "rb") as f:
            blob = f.read()
        head, sep, data = blob.partition(b"\n\n")
        if not sep:
            raise SystemExit("%s: no end of NRRD header" % nrrd)
        fields = dict(line.split(": ", 1) for line in head.decode().splitlines()[1:]
                      if ": " in line)
        if fields.get("type") != "uint8" or fields.get("encoding") != "raw":
            raise SystemExit("%s: expected raw uint8, got %r" % (nrrd, fields))
        dims = [int(v) for v in fields["sizes"].split()]
        if len(data) != dims[0] * dims[1] * dims[2]:
            raise SystemExit("%s: %d bytes of samples for %r" % (nrrd, len(data), dims))
        with open(raw, "wb") as f:
            f.write(data)
        with open(dims_file, "w") as f:
            f.write(" ".join(map(str, dims)))
        os.remove(nrrd)
    with open(dims_file) as f:
        dims = [int(v) for v in f.read().split()]
    return raw, dims


def write_tf(name, work):
    path = os.path.join(work, "%s.tf.csv" % name)
    with open(path, "w") as f:
        f.write("# value,r,g,b,a: sparsevol's default colormap of %s\n" % name)
        for pt in COLORMAPS[name]:
            f.write(",".join("%g" % v for v in pt) + "\n")
    return path


def write_results(a, results):
    out = {
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "cpu": platform.processor() or platform.machine(),
                    "loadavg_end": [round(x, 2) for x in os.getloadavg()]},
        "settings": {"size": a.size, "camera": a.camera, "sample_distance_vox": a.sample_distance,
                     "frames": a.frames, "rounds": a.rounds, "orbit_deg_per_frame": 1.0},
        "results": results,
    }
    text = json.dumps(out, indent=2)
    if a.json:
        with open(a.json, "w") as f:
            f.write(text + "\n")
    return text


def table(path):
    """The markdown table of docs/vtk.md from a results JSON."""
    with open(path) as f:
        out = json.load(f)
    rows = ["| data set | dims | VTK fixed | VTK gpu (llvmpipe) | sparsevol (lavapipe) "
            "| sparsevol vs VTK's best | PSNR sv~fixed / sv~gpu / fixed~gpu | SSIM sv~fixed |",
            "|---|---|---|---|---|---|---|---|"]
    for r in out["results"]:
        m, p = r["median_ms"], r["psnr"]

        def ms(k):
            return "%.0f ms" % m[k] if k in m else "—"

        def db(k):
            v = p.get(k, {}).get("psnr_db", "—")
            return "%.1f" % v if isinstance(v, float) else ("identical" if v is None else v)
        rows.append("| %s | %s | %s | %s | %s | **%.2f×** (rounds %s) | %s / %s / %s dB | %.3f |" % (
            r["dataset"], "×".join(map(str, r["dims"])), ms("fixed"), ms("gpu"),
            ms("sparsevol"), r["speedup_vs_vtk_best"],
            ", ".join("%.2f" % x for x in r["speedup_rounds"]),
            db("fixed~sparsevol"), db("gpu~sparsevol"), db("fixed~gpu"),
            p.get("fixed~sparsevol", {}).get("ssim", float("nan"))))
    return "\n".join(rows)


def main():
    if len(sys.argv) == 3 and sys.argv[1] == "--table":
        print(table(sys.argv[2]))
        return
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", required=True, help="the sparsevol binary")
    ap.add_argument("--vtk-script", required=True, help="vtk_render.py")
    ap.add_argument("--datasets", default="neurons,vessels,molecule,brain")
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--scales", default="", help="per data set NAME=SCALE,... overriding --scale")
    ap.add_argument("--size", default="764x793")
    ap.add_argument("--camera", default="30,20,1.6", help="AZ,EL,DIST as sparsevol's --camera")
    ap.add_argument("--sample-distance", type=float, default=1.0, help="voxels, both renderers")
    ap.add_argument("--frames", type=int, default=5, help="timed frames per run")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved runs per renderer")
    ap.add_argument("--mappers", default="fixed,gpu")
    ap.add_argument("--work", default="/var/tmp/sv-vtk-compare")
    ap.add_argument("--sv-args", default="", help="extra `sparsevol render` arguments, e.g. "
                    "--sv-args='--device NAME' (split on spaces; use the = form)")
    ap.add_argument("--json", help="write the results here")
    # (`vtk-compare.py --table RESULTS.json` prints the markdown table of docs/vtk.md.)
    a = ap.parse_args()

    os.makedirs(a.work, exist_ok=True)
    az, el, dist = (float(v) for v in a.camera.split(","))
    scales = {k: float(v) for k, v in (kv.split("=") for kv in a.scales.split(",") if kv)}
    mappers = [m for m in a.mappers.split(",") if m]
    results = []
    for name in [d for d in a.datasets.split(",") if d]:
        if name not in COLORMAPS:
            raise SystemExit("unknown data set %s; expected one of %s" % (name, list(COLORMAPS)))
        scale = scales.get(name, a.scale)
        raw, dims = export(a.bin, name, scale, a.work)
        tf = write_tf(name, a.work)
        log("%s: %dx%dx%d (scale %g)" % (name, *dims, scale))
        pngs = {m: os.path.join(a.work, "%s-vtk-%s.png" % (name, m)) for m in mappers}
        pngs["sparsevol"] = os.path.join(a.work, "%s-sparsevol.png" % name)
        vtk_cmd = {m: [sys.executable, a.vtk_script, raw, *map(str, dims), "--tf", tf,
                       "--size", a.size, "--azimuth", str(az), "--elevation", str(el),
                       "--dist", str(dist), "--mapper", m,
                       "--sample-distance", str(a.sample_distance),
                       "--frames", str(a.frames), "--out", pngs[m], "--window", "egl"]
                   for m in mappers}
        sv_cmd = [a.bin, "render", "--raw", raw, "--dims", ",".join(map(str, dims)),
                  "--type", "u8", "--tf", tf, "--size", a.size, "--camera", a.camera,
                  "--slice-spacing", str(a.sample_distance), "--frames", str(a.frames + 1),
                  "--orbit", "1", "--json", "--out", pngs["sparsevol"], *a.sv_args.split()]
        runs = {k: [] for k in pngs}
        walls = {k: [] for k in pngs}
        for r in range(a.rounds):
            for m in mappers:
                j, w = run_json(vtk_cmd[m])
                runs[m].append(j)
                walls[m].append(w)
                log("  round %d vtk %-5s median %8.1f ms (first %8.1f)"
                    % (r, m, j["median_ms"], j["first_frame_ms"]))
            j, w = run_json(sv_cmd)
            runs["sparsevol"].append(j)
            walls["sparsevol"].append(w)
            log("  round %d sparsevol median %8.1f ms" % (r, j["timings_ms"]["frame_median"]))
        # The colormap CSV reproduces sparsevol's own default exactly.
        own = os.path.join(a.work, "%s-sparsevol-default-tf.png" % name)
        subprocess.run([a.bin, "render", "--dataset", name, "--scale", str(scale),
                        "--size", a.size, "--camera", a.camera, "--slice-spacing",
                        str(a.sample_distance), "--out", own], check=True,
                       capture_output=True)
        own_psnr = psnr(read_png(own), read_png(pngs["sparsevol"]))
        if own_psnr is not None:
            log("  warning: the CSV colormap differs from sparsevol's default (PSNR %s dB):"
                " update COLORMAPS from src/core/datasets.rs" % own_psnr)

        med = {m: statistics.median(j["median_ms"] for j in runs[m]) for m in mappers}
        med["sparsevol"] = statistics.median(j["timings_ms"]["frame_median"]
                                             for j in runs["sparsevol"])
        # Ratios within each round (the three ran back to back), then their median.
        best_vtk = min(mappers, key=lambda m: med[m])
        ratio_rounds = [min(runs[m][r]["median_ms"] for m in mappers)
                        / runs["sparsevol"][r]["timings_ms"]["frame_median"]
                        for r in range(a.rounds)]
        imgs = {k: read_png(p) for k, p in pngs.items()}
        keys = list(imgs)
        pairs = {}
        for i in range(len(keys)):
            for k2 in keys[i + 1:]:
                k1 = keys[i]
                pairs["%s~%s" % (k1, k2)] = {"psnr_db": psnr(imgs[k1], imgs[k2]),
                                             "ssim": round(ssim(imgs[k1], imgs[k2]), 4)}
        first = runs[mappers[0]][0]
        sv0 = runs["sparsevol"][0]
        res = {
            "dataset": name, "scale": scale, "dims": dims,
            "median_ms": {k: round(v, 1) for k, v in med.items()},
            "vtk_best": best_vtk,
            "speedup_vs_vtk_best": round(statistics.median(ratio_rounds), 2),
            "speedup_rounds": [round(x, 2) for x in ratio_rounds],
            "psnr": pairs,
            "csv_colormap_identical_to_default": own_psnr is None,
            "sparsevol": {"bricks": sv0["bricks"], "slices": sv0["slices"],
                          "polygons": sv0["polygons"], "device": sv0["device"],
                          "timings_ms": sv0["timings_ms"]},
            "vtk": {m: {"first_frame_ms": [j["first_frame_ms"] for j in runs[m]],
                        "median_cpu_ms": [j.get("median_cpu_ms") for j in runs[m]],
                        "gl_renderer": runs[m][0].get("gl_renderer"),
                        "window": runs[m][0].get("window_class")} for m in mappers},
            "runs_median_ms": {k: [j["median_ms"] if k != "sparsevol"
                                   else j["timings_ms"]["frame_median"] for j in v]
                               for k, v in runs.items()},
            "pngs": pngs,
            "vtk_version": first.get("vtk_version"),
        }
        results.append(res)
        write_results(a, results)  # after each data set: a long run keeps what it has
        log("  => fixed %s gpu %s sparsevol %s ms; x%.2f vs VTK %s; PSNR %s"
            % (med.get("fixed"), med.get("gpu"), round(med["sparsevol"], 1),
               res["speedup_vs_vtk_best"], best_vtk,
               {k: v["psnr_db"] for k, v in pairs.items()}))
    print(write_results(a, results))

if __name__ == "__main__":
    main()
