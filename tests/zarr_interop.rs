//! OME-Zarr against writers we did not write: fixtures made by PyPI `zarr` and
//! `ome-zarr` (scripts/make-zarr-fixtures.py, run by scripts/fetch-test-data.sh) in
//! Zarr v2 and v3, with and without sharding, blosc / zstd / gzip, compared voxel for
//! voxel with the same array as NRRD; damaged copies give clear errors; our own
//! writer round-trips; the HTTP store reads the same files from a local server.

mod common;

use std::path::{Path, PathBuf};

use sparsevol::core::chunked::{ChunkSource, VolumeChunks};
use sparsevol::core::io::{self, zarr};
use sparsevol::core::{Volume, VoxelData};

fn fixtures() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/zarr");
    assert!(
        dir.join("VERSION").is_file(),
        "the OME-Zarr fixtures are missing: run `make test-deps` (scripts/fetch-test-data.sh \
         writes them into {} with PyPI zarr/ome-zarr)",
        dir.display()
    );
    dir
}

fn nrrd(name: &str) -> Volume {
    io::read_volume(&fixtures().join(name)).unwrap().0
}

fn open(name: &str, level: zarr::Level) -> zarr::ZarrSource {
    let p = fixtures().join(name);
    zarr::open(&p.to_string_lossy(), level).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn samples(v: &Volume) -> &[u16] {
    match v.data() {
        VoxelData::U16(s) => s,
        other => panic!("expected u16, got {}", other.voxel_type()),
    }
}

/// Every chunk of `src`, placed by its box, must rebuild `expect`.
fn assert_chunks_rebuild(src: &dyn ChunkSource, expect: &Volume) {
    assert_eq!(src.dims(), expect.dims(), "{}", src.describe());
    let want = samples(expect);
    let mut seen = vec![0u8; want.len()];
    let g = src.chunk_grid();
    for cz in 0..g[2] {
        for cy in 0..g[1] {
            for cx in 0..g[0] {
                let (lo, size) = src.chunk_box([cx, cy, cz]);
                let VoxelData::U16(c) = src.read_chunk([cx, cy, cz]).unwrap() else {
                    panic!("type");
                };
                assert_eq!(c.len(), size.iter().product::<usize>());
                let mut n = 0;
                for z in 0..size[2] {
                    for y in 0..size[1] {
                        for x in 0..size[0] {
                            let i = expect.index(lo[0] + x, lo[1] + y, lo[2] + z);
                            assert_eq!(
                                c[n],
                                want[i],
                                "{} chunk {:?} sample {:?}",
                                src.describe(),
                                [cx, cy, cz],
                                [lo[0] + x, lo[1] + y, lo[2] + z]
                            );
                            seen[i] += 1;
                            n += 1;
                        }
                    }
                }
            }
        }
    }
    assert!(seen.iter().all(|&s| s == 1), "chunks tile the volume");
    assert!(src.read_chunk(g).is_err(), "a chunk outside the grid fails");
}

fn world_rows(v: &glam::DMat4) -> [[f64; 4]; 4] {
    sparsevol::core::world::rows(v)
}

#[test]
fn ome_zarr_fixtures_match_nrrd_voxel_for_voxel() {
    let plain = nrrd("sparse.nrrd");
    let scaled = nrrd("scaled.nrrd");
    // (fixture, expected world from the NRRD twin, read chunk shape x y z, levels)
    let scale_only = glam::DMat4::from_diagonal(glam::DVec4::new(0.5, 0.75, 2.0, 1.0));
    let cases: [(&str, glam::DMat4, [usize; 3], usize); 7] = [
        ("v04_blosc.ome.zarr", scale_only, [8, 8, 8], 2),
        ("v05_default.ome.zarr", scale_only, [16, 16, 16], 2),
        (
            "v05_sharded_blosc.ome.zarr",
            plain.world_from_voxel(),
            [8, 8, 8],
            1,
        ),
        ("v05_zstd.ome.zarr", plain.world_from_voxel(), [8, 16, 8], 1),
        (
            "v05_sharded_gzip_xzy.ome.zarr",
            scaled.world_from_voxel(),
            [8, 8, 8],
            1,
        ),
        (
            "v04_gzip_tczyx.ome.zarr",
            plain.world_from_voxel(),
            [8, 8, 8],
            1,
        ),
        ("plain_v3.zarr", plain.world_from_voxel(), [8, 8, 8], 1),
    ];
    for (name, world, chunk, levels) in cases {
        let src = open(name, zarr::Level::Index(0));
        assert_eq!(src.levels().len(), levels, "{name}");
        assert_eq!(src.chunk_shape(), chunk, "{name}");
        assert_eq!(
            world_rows(&src.world_from_voxel()),
            world_rows(&world),
            "{name}"
        );
        let (v, notes) = src.read_volume(&|_, _| {}).unwrap();
        assert_eq!(v.dims(), plain.dims(), "{name}");
        assert!(samples(&v) == samples(&plain), "{name}: samples differ");
        assert_eq!(
            world_rows(&v.world_from_voxel()),
            world_rows(&world),
            "{name}"
        );
        assert_chunks_rebuild(&src, &plain);
        if name.contains("tczyx") {
            let all = notes.join("; ");
            assert!(all.contains("time point 0"), "{name}: {all}");
            assert!(all.contains("channel 0"), "{name}: {all}");
        }
        if name.starts_with("plain") {
            assert!(notes.iter().any(|n| n.contains("without OME")), "{notes:?}");
        }
    }
}

#[test]
fn coarser_levels_and_auto_follow_the_metadata() {
    let src = open("v04_blosc.ome.zarr", zarr::Level::Index(1));
    let l = src.levels();
    assert_eq!(l[0].dims, [37, 29, 23]);
    assert_eq!(l[1].dims, [18, 14, 23], "ome-zarr halves y and x only");
    assert_eq!(src.dims(), [18, 14, 23]);
    // scale and translation straight from the metadata (x, y, z).
    let m = src.world_from_voxel();
    assert!((m.x_axis.x - 1.0277777777777777).abs() < 1e-12, "{m}");
    assert!((m.y_axis.y - 1.5535714285714288).abs() < 1e-12, "{m}");
    assert!((m.w_axis.x - 0.26388888888888884).abs() < 1e-12, "{m}");
    let auto = open("v04_blosc.ome.zarr", zarr::Level::Auto);
    assert_eq!(auto.level(), 0, "a small image fits: the finest level");
    let e = zarr::open(
        &fixtures().join("v04_blosc.ome.zarr").to_string_lossy(),
        zarr::Level::Index(2),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("levels 0..=1"), "{e}");
}

fn bad(name: &str) -> String {
    let p = fixtures().join("bad").join(name);
    match zarr::open(&p.to_string_lossy(), zarr::Level::Index(0)) {
        Err(e) => e.to_string(),
        Ok(src) => match src.read_volume(&|_, _| {}) {
            Err(e) => e.to_string(),
            Ok(_) => panic!("{name} was read without an error"),
        },
    }
}

#[test]
fn bad_zarr_inputs_fail_with_clear_errors() {
    let cases = [
        (
            "missing_zarr_json.ome.zarr",
            &["0", "zarr.json", "missing"][..],
        ),
        (
            "missing_zarray.ome.zarr",
            &["s0", "zarr.json", "missing"][..],
        ),
        (
            "wrong_size_chunk.zarr",
            &["chunk c/0/0/0", "wrong_size_chunk.zarr"][..],
        ),
        ("unknown_codec.ome.zarr", &["frobnicate"][..]),
        (
            "truncated_chunk.ome.zarr",
            &["chunk 0/c/0/0/0", "truncated_chunk.ome.zarr"][..],
        ),
        ("lying_chunk_shape.zarr", &["chunk c/0/0/0"][..]),
        (
            "axes_mismatch.ome.zarr",
            &[
                "axes_mismatch.ome.zarr/zarr.json",
                "multiscales[0]",
                "for 2 axes",
            ][..],
        ),
        (
            "not_zarr.zarr",
            &["not_zarr.zarr", "zarr.json", "not a Zarr"][..],
        ),
    ];
    for (name, wants) in cases {
        let e = bad(name);
        for w in wants {
            assert!(e.contains(w), "{name}: `{w}` not in: {e}");
        }
    }
}

#[test]
fn identity_changes_with_the_data_and_metadata() {
    let dir = common::scratch("zarr-identity");
    let copy = dir.join("img.ome.zarr");
    copy_dir(&fixtures().join("v05_zstd.ome.zarr"), &copy);
    let id = || {
        zarr::open(&copy.to_string_lossy(), zarr::Level::Index(0))
            .unwrap()
            .identity()
    };
    let a = id();
    assert_eq!(a, id(), "stable when nothing changed");
    // Rewrite one chunk with other bytes (size changes).
    let chunk = copy.join("0/c/0/0/0");
    let mut bytes = std::fs::read(&chunk).unwrap();
    bytes.extend_from_slice(&[0; 3]);
    std::fs::write(&chunk, bytes).unwrap();
    let b = id();
    assert_ne!(a, b, "a changed chunk changes the identity");
    let meta = copy.join("zarr.json");
    let text = std::fs::read_to_string(&meta)
        .unwrap()
        .replace("fixture", "renamed");
    std::fs::write(&meta, text).unwrap();
    assert_ne!(b, id(), "changed metadata changes the identity");
    let _ = std::fs::remove_dir_all(&dir);
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let t = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), t).unwrap();
        }
    }
}

/// The 2×2×2 rounded mean of `v` (the writer's coarser level), computed directly.
fn half_mean(v: &Volume) -> (Vec<u16>, [usize; 3]) {
    let d = v.dims();
    let h = d.map(|n| n.div_ceil(2));
    let s = samples(v);
    let mut out = Vec::new();
    for z in 0..h[2] {
        for y in 0..h[1] {
            for x in 0..h[0] {
                let (mut sum, mut n) = (0u64, 0u64);
                for (dx, dy, dz) in (0..8).map(|i| (i & 1, (i >> 1) & 1, i >> 2)) {
                    let (fx, fy, fz) = (2 * x + dx, 2 * y + dy, 2 * z + dz);
                    if fx < d[0] && fy < d[1] && fz < d[2] {
                        sum += s[v.index(fx, fy, fz)] as u64;
                        n += 1;
                    }
                }
                out.push(((sum + n / 2) / n) as u16);
            }
        }
    }
    (out, h)
}

#[test]
fn writer_round_trips_and_builds_the_mean_pyramid() {
    let dir = common::scratch("zarr-write");
    let v = nrrd("scaled.nrrd");
    let out = dir.join("w.ome.zarr");
    // Odd source chunks that straddle the writer's 16³ chunks: the rows and cache
    // must still read every sample once.
    let src = VolumeChunks::new(&v, [5, 7, 3], "scaled");
    let opts = zarr::WriteOptions {
        chunk: 16,
        ..Default::default()
    };
    let w = zarr::write_ome_zarr(&src, &out, &opts).unwrap();
    assert_eq!(w.levels, vec![[37, 29, 23], [19, 15, 12], [10, 8, 6]]);
    assert!(
        w.chunks_stored < w.chunks_total,
        "all-zero chunks are skipped"
    );
    assert!(w.notes.is_empty(), "{:?}", w.notes);
    let back = zarr::open(&out.to_string_lossy(), zarr::Level::Index(0)).unwrap();
    let (b, _) = back.read_volume(&|_, _| {}).unwrap();
    assert!(samples(&b) == samples(&v), "level 0 round-trips");
    assert_eq!(
        world_rows(&b.world_from_voxel()),
        world_rows(&v.world_from_voxel())
    );
    let (l1, _) = zarr::open(&out.to_string_lossy(), zarr::Level::Index(1))
        .unwrap()
        .read_volume(&|_, _| {})
        .unwrap();
    let (want, h) = half_mean(&v);
    assert_eq!(l1.dims(), h);
    assert!(samples(&l1) == want.as_slice(), "level 1 is the 2x2x2 mean");
    // Level 1's sample i sits at the centre of fine samples 2i, 2i+1.
    let p = l1.world_from_voxel().transform_point3(glam::DVec3::ZERO);
    let q = v
        .world_from_voxel()
        .transform_point3(glam::DVec3::splat(0.5));
    assert!((p - q).length() < 1e-9, "{p} vs {q}");
    // No temporary directory left beside it.
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(left, vec!["w.ome.zarr".to_string()], "{left:?}");
    // Re-chunking one OME-Zarr into another (sharded 8³ → 64³), replacing the old one.
    let sharded = open("v05_sharded_blosc.ome.zarr", zarr::Level::Index(0));
    zarr::write_ome_zarr(&sharded, &out, &zarr::WriteOptions::default()).unwrap();
    let again = zarr::open(&out.to_string_lossy(), zarr::Level::Index(0)).unwrap();
    assert_eq!(again.chunk_shape(), [64, 64, 64]);
    let (c, _) = again.read_volume(&|_, _| {}).unwrap();
    assert!(samples(&c) == samples(&nrrd("sparse.nrrd")));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn writer_refuses_to_replace_a_non_zarr_path_and_leaves_nothing() {
    let dir = common::scratch("zarr-refuse");
    let v = nrrd("sparse.nrrd");
    let file = dir.join("x.ome.zarr");
    std::fs::write(&file, b"not zarr").unwrap();
    let e = zarr::write_ome_zarr(
        &VolumeChunks::new(&v, [64; 3], "v"),
        &file,
        &Default::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("not a Zarr hierarchy"), "{e}");
    assert_eq!(std::fs::read(&file).unwrap(), b"not zarr");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A `python3 -m http.server` on a free local port, serving `dir`; killed on drop.
struct Server {
    child: std::process::Child,
    url: String,
}

impl Server {
    fn start(dir: &Path) -> Server {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let child = std::process::Command::new("python3")
            .args([
                "-m",
                "http.server",
                &port.to_string(),
                "--bind",
                "127.0.0.1",
                "--directory",
            ])
            .arg(dir)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("python3 (for the local HTTP server)");
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                std::time::Instant::now() < deadline,
                "http.server did not start"
            );
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        Server {
            child,
            url: format!("http://127.0.0.1:{port}"),
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn http_store_reads_the_same_samples_and_names_the_failing_url() {
    let server = Server::start(&fixtures());
    let plain = nrrd("sparse.nrrd");
    for name in ["v05_sharded_blosc.ome.zarr", "v04_blosc.ome.zarr"] {
        let url = format!("{}/{name}", server.url);
        let src = zarr::open(&url, zarr::Level::Index(0)).unwrap_or_else(|e| panic!("{url}: {e}"));
        let (v, _) = src.read_volume(&|_, _| {}).unwrap();
        assert!(samples(&v) == samples(&plain), "{url}");
        assert!(src.identity().contains(&url), "{}", src.identity());
    }
    let url = format!("{}/bad/truncated_chunk.ome.zarr", server.url);
    let e = zarr::open(&url, zarr::Level::Index(0))
        .unwrap()
        .read_volume(&|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains(&format!("{url}/0/c/0/0/0")), "{e}");
    let url = format!("{}/no_such.ome.zarr", server.url);
    let e = zarr::open(&url, zarr::Level::Index(0))
        .unwrap_err()
        .to_string();
    assert!(e.contains(&url) && e.contains("zarr.json"), "{e}");
}

/// Decode throughput by codec (a benchmark, not a test: `--ignored`). Reads the arrays
/// scripts/make-zarr-bench.py writes into `$SPARSEVOL_ZARR_BENCH`: the whole-volume
/// read, median of 5, as decoded GB/s; and the open (metadata) time, median of 5.
#[test]
#[ignore]
fn decode_throughput_by_codec() {
    let dir = PathBuf::from(
        std::env::var("SPARSEVOL_ZARR_BENCH").expect("set SPARSEVOL_ZARR_BENCH to a directory"),
    );
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    for name in [
        "raw",
        "zstd",
        "gzip",
        "blosc-lz4",
        "blosc-zstd",
        "sharded-zstd",
    ] {
        let p = dir.join(format!("{name}.zarr"));
        let mut opens = Vec::new();
        let mut reads = Vec::new();
        let mut bytes = 0;
        for _ in 0..5 {
            let t = std::time::Instant::now();
            let src = zarr::open(&p.to_string_lossy(), zarr::Level::Index(0)).unwrap();
            opens.push(t.elapsed().as_secs_f64());
            let t = std::time::Instant::now();
            let (v, _) = src.read_volume(&|_, _| {}).unwrap();
            reads.push(t.elapsed().as_secs_f64());
            bytes = v.bytes();
        }
        let stored: u64 = std::fs::read_dir(p.join("c"))
            .map(|_| dir_bytes(&p))
            .unwrap_or(0);
        println!(
            "{name:>13}: {:.3} GB/s decoded ({:.1} ms for {:.1} MiB; {:.2} MiB stored), open {:.2} ms",
            bytes as f64 / median(reads.clone()) / 1e9,
            median(reads) * 1e3,
            bytes as f64 / (1 << 20) as f64,
            stored as f64 / (1 << 20) as f64,
            median(opens) * 1e3
        );
    }
}

fn dir_bytes(p: &Path) -> u64 {
    std::fs::read_dir(p)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            if e.file_type().unwrap().is_dir() {
                dir_bytes(&e.path())
            } else {
                e.metadata().unwrap().len()
            }
        })
        .sum()
}
