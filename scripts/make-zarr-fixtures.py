#!/usr/bin/env python3
"""Writes the OME-Zarr interop fixtures of tests/zarr_interop.rs with writers we did not
write (PyPI `zarr` and `ome-zarr`), plus the same arrays as NRRD for voxel-for-voxel
comparison, plus damaged copies for the bad-input tests.

Usage: make-zarr-fixtures.py OUT_DIR   (run by scripts/fetch-test-data.sh in its venv)

Every volume is the same deterministic u16 array (x fastest in NRRD, z y x in Zarr)
with odd sizes so that edge chunks are partial; `sparse.nrrd` holds it.
"""
import json
import os
import shutil
import sys

import numpy as np
import zarr
from zarr.codecs import BloscCodec, BytesCodec, GzipCodec, ZstdCodec

from ome_zarr.format import FormatV04, FormatV05
from ome_zarr.io import parse_url
from ome_zarr.writer import write_image

X, Y, Z = 37, 29, 23


def volume():
    z, y, x = np.meshgrid(np.arange(Z), np.arange(Y), np.arange(X), indexing="ij")
    v = (x * 7 + y * 13 + z * 31) % 1000
    # Sparse: most samples zero, so all-zero chunks exist (missing chunk files).
    v[(x + y + z) % 5 != 0] = 0
    v[z > 15] = 0
    return v.astype(np.uint16)


def write_nrrd(path, v, spacing=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0)):
    """v: numpy array (z, y, x), written x fastest."""
    zyx = v.shape
    header = (
        "NRRD0004\n"
        f"type: {'uint16' if v.dtype == np.uint16 else 'float'}\n"
        "dimension: 3\n"
        f"sizes: {zyx[2]} {zyx[1]} {zyx[0]}\n"
        "space dimension: 3\n"
        f"space directions: ({spacing[0]},0,0) (0,{spacing[1]},0) (0,0,{spacing[2]})\n"
        f"space origin: ({origin[0]},{origin[1]},{origin[2]})\n"
        "encoding: raw\n"
        "endian: little\n\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode())
        f.write(np.ascontiguousarray(v).astype(v.dtype.newbyteorder("<")).tobytes())


def ome_attrs(version, axes, scale, translation, path="0"):
    ms = {
        "axes": axes,
        "datasets": [
            {
                "path": path,
                "coordinateTransformations": [
                    {"type": "scale", "scale": scale},
                    {"type": "translation", "translation": translation},
                ],
            }
        ],
        "name": "fixture",
    }
    if version == "0.4":
        ms["version"] = "0.4"
        return {"multiscales": [ms]}
    return {"ome": {"version": "0.5", "multiscales": [ms]}}


SPACE = [{"name": n, "type": "space", "unit": "micrometer"} for n in "zyx"]


def main(out):
    if os.path.exists(out):
        shutil.rmtree(out)
    os.makedirs(out)
    v = volume()
    write_nrrd(os.path.join(out, "sparse.nrrd"), v)
    write_nrrd(os.path.join(out, "scaled.nrrd"), v, (0.5, 0.75, 2.0), (3.0, -4.0, 10.0))

    # 1. ome-zarr, NGFF 0.4 on Zarr v2, blosc, a pyramid, physical scale.
    from numcodecs import Blosc
    loc = parse_url(os.path.join(out, "v04_blosc.ome.zarr"), mode="w", fmt=FormatV04())
    root = zarr.open_group(loc.store, mode="w", zarr_format=2)
    write_image(
        v, root, fmt=FormatV04(), axes="zyx", scale_factors=(2,),
        storage_options=dict(chunks=(8, 8, 8), compressor=Blosc(cname="zstd", clevel=3)),
        scale=dict(z=2.0, y=0.75, x=0.5),
    )

    # 2. ome-zarr, NGFF 0.5 on Zarr v3 (its default codecs: zstd), a pyramid.
    loc = parse_url(os.path.join(out, "v05_default.ome.zarr"), mode="w", fmt=FormatV05())
    root = zarr.open_group(loc.store, mode="w", zarr_format=3)
    write_image(
        v, root, fmt=FormatV05(), axes="zyx", scale_factors=(2,),
        storage_options=dict(chunks=(16, 16, 16)),
        scale=dict(z=2.0, y=0.75, x=0.5),
    )

    # 3. zarr v3, sharded (8^3 inner chunks in 16^3 shards), blosc inside, NGFF 0.5.
    g = zarr.open_group(os.path.join(out, "v05_sharded_blosc.ome.zarr"), mode="w", zarr_format=3)
    a = g.create_array("0", shape=v.shape, dtype="uint16", chunks=(8, 8, 8), shards=(16, 16, 16),
                       compressors=BloscCodec(cname="lz4", clevel=5, shuffle="shuffle"),
                       dimension_names=["z", "y", "x"], fill_value=0)
    a[:] = v
    g.attrs.update(ome_attrs("0.5", SPACE, [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]))

    # 4. zarr v3, zstd, no sharding, NGFF 0.5.
    g = zarr.open_group(os.path.join(out, "v05_zstd.ome.zarr"), mode="w", zarr_format=3)
    a = g.create_array("0", shape=v.shape, dtype="uint16", chunks=(8, 16, 8),
                       compressors=ZstdCodec(level=3), fill_value=0)
    a[:] = v
    g.attrs.update(ome_attrs("0.5", SPACE, [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]))

    # 5. zarr v3, sharded, gzip, axes stored x z y (not the usual order), NGFF 0.5.
    g = zarr.open_group(os.path.join(out, "v05_sharded_gzip_xzy.ome.zarr"), mode="w", zarr_format=3)
    xzy = np.ascontiguousarray(np.transpose(v, (2, 0, 1)))
    a = g.create_array("0", shape=xzy.shape, dtype="uint16", chunks=(8, 8, 8), shards=(16, 8, 16),
                       compressors=GzipCodec(level=5), fill_value=0)
    a[:] = xzy
    axes = [{"name": n, "type": "space"} for n in "xzy"]
    g.attrs.update(ome_attrs("0.5", axes, [0.5, 2.0, 0.75], [3.0, 10.0, -4.0]))

    # 6. zarr v2, gzip, t c z y x with 2 time points and 3 channels, NGFF 0.4.
    g = zarr.open_group(os.path.join(out, "v04_gzip_tczyx.ome.zarr"), mode="w", zarr_format=2)
    tc = np.zeros((2, 3) + v.shape, dtype=np.uint16)
    tc[0, 0] = v
    tc[0, 1] = 7
    tc[1, 0] = 9
    from numcodecs import GZip
    a = g.create_array("0", shape=tc.shape, dtype="uint16", chunks=(1, 1, 8, 8, 8),
                       compressors=GZip(level=5), fill_value=0)
    a[:] = tc
    axes = [{"name": "t", "type": "time"}, {"name": "c", "type": "channel"}] + SPACE
    g.attrs.update(ome_attrs("0.4", axes, [1.0, 1.0, 1.0, 1.0, 1.0], [0.0] * 5))

    # 7. A plain zarr v3 array (no OME metadata), uncompressed: also the base of the
    #    damaged copies.
    a = zarr.create_array(os.path.join(out, "plain_v3.zarr"), shape=v.shape, dtype="uint16",
                          chunks=(8, 8, 8), compressors=None, fill_value=0,
                          dimension_names=["z", "y", "x"])
    a[:] = v

    # Bad inputs, each a damaged copy of a good one.
    bad = os.path.join(out, "bad")
    os.makedirs(bad)

    def copy(src, name):
        dst = os.path.join(bad, name)
        shutil.copytree(os.path.join(out, src), dst)
        return dst

    def edit_json(path, fn):
        with open(path) as f:
            doc = json.load(f)
        fn(doc)
        with open(path, "w") as f:
            json.dump(doc, f)

    # a. The level's zarr.json is gone.
    d = copy("v05_zstd.ome.zarr", "missing_zarr_json.ome.zarr")
    os.remove(os.path.join(d, "0", "zarr.json"))
    # b. The v2 level's .zarray is gone.
    d = copy("v04_blosc.ome.zarr", "missing_zarray.ome.zarr")
    os.remove(os.path.join(d, "s0", ".zarray"))
    # c. An uncompressed chunk with the wrong number of bytes.
    d = copy("plain_v3.zarr", "wrong_size_chunk.zarr")
    chunk = os.path.join(d, "c", "0", "0", "0")
    with open(chunk, "ab") as f:
        f.write(b"\0" * 100)
    # d. A codec nobody knows.
    d = copy("v05_zstd.ome.zarr", "unknown_codec.ome.zarr")
    edit_json(os.path.join(d, "0", "zarr.json"),
              lambda m: m["codecs"].append({"name": "frobnicate", "configuration": {}}))
    # e. A zstd chunk cut in half.
    d = copy("v05_zstd.ome.zarr", "truncated_chunk.ome.zarr")
    chunk = os.path.join(d, "0", "c", "0", "0", "0")
    size = os.path.getsize(chunk)
    with open(chunk, "r+b") as f:
        f.truncate(size // 2)
    # f. Metadata lying about the shape: chunks said to be 16^3, stored as 8^3.
    d = copy("plain_v3.zarr", "lying_chunk_shape.zarr")
    edit_json(os.path.join(d, "zarr.json"),
              lambda m: m["chunk_grid"]["configuration"].update(chunk_shape=[16, 16, 16]))
    # g. OME axes that do not match the array's dimensions.
    d = copy("v05_zstd.ome.zarr", "axes_mismatch.ome.zarr")
    edit_json(os.path.join(d, "zarr.json"),
              lambda m: m["attributes"]["ome"]["multiscales"][0]["axes"].pop(0))
    # h. A directory that is not Zarr at all.
    os.makedirs(os.path.join(bad, "not_zarr.zarr"))
    with open(os.path.join(out, "VERSION"), "w") as f:
        f.write(f"zarr {zarr.__version__}\n")
    print(f"wrote fixtures into {out} with zarr {zarr.__version__}")


if __name__ == "__main__":
    main(sys.argv[1])
