#!/usr/bin/env python3
"""Writes one 256^3 u16 sparse volume (about 3 % non-zero: random bright blobs with noise)
in several Zarr codecs, for the ignored decode benchmark in tests/zarr_interop.rs.

Usage: make-zarr-bench.py OUT_DIR  (then SPARSEVOL_ZARR_BENCH=OUT_DIR cargo test --release
--test zarr_interop decode_throughput -- --ignored --nocapture)
"""
import os
import shutil
import sys

import numpy as np
import zarr
from zarr.codecs import BloscCodec, GzipCodec, ZstdCodec

N = 256


def volume():
    rng = np.random.default_rng(7)
    v = np.zeros((N, N, N), dtype=np.float32)
    for _ in range(60):
        c = rng.uniform(0, N, 3)
        r = rng.uniform(3, 9)
        lo = np.maximum((c - 3 * r).astype(int), 0)
        hi = np.minimum((c + 3 * r).astype(int) + 1, N)
        z, y, x = np.ogrid[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
        d2 = (z - c[0]) ** 2 + (y - c[1]) ** 2 + (x - c[2]) ** 2
        v[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] += 4000.0 * np.exp(-d2 / (2 * r * r))
    v[v < 200] = 0
    noise = rng.integers(0, 50, v.shape)
    v = np.where(v > 0, v + noise, 0)
    return v.astype(np.uint16)


def main(out):
    if os.path.exists(out):
        shutil.rmtree(out)
    os.makedirs(out)
    v = volume()
    print("non-zero fraction", float((v > 0).mean()))
    cases = {
        "raw": None,
        "zstd": ZstdCodec(level=3),
        "gzip": GzipCodec(level=5),
        "blosc-lz4": BloscCodec(cname="lz4", clevel=5, shuffle="shuffle"),
        "blosc-zstd": BloscCodec(cname="zstd", clevel=3, shuffle="shuffle"),
    }
    for name, codec in cases.items():
        a = zarr.create_array(os.path.join(out, name + ".zarr"), shape=v.shape, dtype="uint16",
                              chunks=(64, 64, 64), compressors=codec, fill_value=0,
                              dimension_names=["z", "y", "x"], config={"write_empty_chunks": True})
        a[:] = v
    a = zarr.create_array(os.path.join(out, "sharded-zstd.zarr"), shape=v.shape, dtype="uint16",
                          chunks=(32, 32, 32), shards=(128, 128, 128), compressors=ZstdCodec(level=3),
                          fill_value=0, dimension_names=["z", "y", "x"], config={"write_empty_chunks": True})
    a[:] = v


if __name__ == "__main__":
    main(sys.argv[1])
