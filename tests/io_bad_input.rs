//! Bad input never panics: each case returns an error naming the file, the field and
//! what was expected (or, for non-finite floats, a volume and a note), and the CLI
//! exits non-zero with the message.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{generated, scratch, values};
use sparsevol::core::io::{self, colormap, nrrd};

fn nrrd_file(dir: &Path, name: &str, header: &str, data: &[u8]) -> PathBuf {
    let p = dir.join(name);
    let mut bytes = header.as_bytes().to_vec();
    bytes.extend_from_slice(data);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// Reads `p` (catching panics) and returns the error text.
fn err(p: &Path) -> String {
    let r = std::panic::catch_unwind(|| io::read_volume(p));
    match r {
        Err(_) => panic!("reading {} panicked", p.display()),
        Ok(Ok(_)) => panic!("reading {} succeeded", p.display()),
        Ok(Err(e)) => e.to_string(),
    }
}

fn assert_msg(e: &str, parts: &[&str]) {
    for p in parts {
        assert!(e.contains(p), "`{p}` not in: {e}");
    }
}

const H8: &str = "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 4 4 4\nencoding: raw\n\n";

#[test]
fn truncated_raw_data() {
    let dir = scratch("bad-trunc");
    let p = nrrd_file(&dir, "t.nrrd", H8, &[0u8; 63]);
    assert_msg(
        &err(&p),
        &["t.nrrd: data:", "63 bytes", "need 64", "file truncated"],
    );
}

#[test]
fn truncated_gzip_data() {
    let dir = scratch("bad-trunc-gz");
    let v = generated("u16");
    let p = dir.join("g.nrrd");
    nrrd::write(&p, &v, true).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    let cut = dir.join("cut.nrrd");
    std::fs::write(&cut, &bytes[..bytes.len() - 200]).unwrap();
    let e = err(&cut);
    assert!(e.contains("cut.nrrd: data:"), "{e}");
    assert!(e.contains("gzip stream"), "{e}");
}

#[test]
fn header_and_data_size_mismatch() {
    let dir = scratch("bad-long");
    let p = nrrd_file(&dir, "l.nrrd", H8, &[0u8; 65]);
    assert_msg(
        &err(&p),
        &["l.nrrd: data:", "65 bytes", "need 64", "file too long"],
    );
    let m = dir.join("m.mha");
    let mut b =
        b"NDims = 3\nDimSize = 2 2 2\nElementType = MET_USHORT\nElementDataFile = LOCAL\n".to_vec();
    b.extend([0u8; 10]);
    std::fs::write(&m, b).unwrap();
    assert_msg(
        &err(&m),
        &["m.mha: data:", "10 bytes", "need 16", "file truncated"],
    );
}

#[test]
fn missing_detached_data_file() {
    let dir = scratch("bad-detached");
    let p = nrrd_file(
        &dir,
        "d.nhdr",
        "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\ndata file: nothere.raw\n",
        b"",
    );
    assert_msg(&err(&p), &["nothere.raw"]);
}

#[test]
fn unknown_encoding_and_types() {
    let dir = scratch("bad-enc");
    let p = nrrd_file(
        &dir,
        "e.nrrd",
        "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: bzip2\n\n",
        &[0; 8],
    );
    assert_msg(
        &err(&p),
        &["e.nrrd: encoding:", "`bzip2`", "expected raw or gzip"],
    );
    let p = nrrd_file(
        &dir,
        "t.nrrd",
        "NRRD0004\ntype: long long\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n\n",
        &[0; 64],
    );
    assert_msg(
        &err(&p),
        &["t.nrrd: type:", "`long long`", "expected one of"],
    );
    let m = dir.join("t.mha");
    std::fs::write(
        &m,
        "NDims = 3\nDimSize = 2 2 2\nElementType = MET_FLOAT_MATRIX\nElementDataFile = LOCAL\n",
    )
    .unwrap();
    assert_msg(
        &err(&m),
        &[
            "t.mha: ElementType:",
            "MET_FLOAT_MATRIX",
            "expected MET_UCHAR",
        ],
    );
    // NIfTI complex64
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    for (i, d) in [3i16, 2, 2, 2, 1, 1, 1, 1].iter().enumerate() {
        h[40 + 2 * i..42 + 2 * i].copy_from_slice(&d.to_le_bytes());
    }
    h[70..72].copy_from_slice(&32i16.to_le_bytes());
    h[72..74].copy_from_slice(&64i16.to_le_bytes());
    h[108..112].copy_from_slice(&352f32.to_le_bytes());
    h[344..348].copy_from_slice(b"n+1\0");
    h.extend([0u8; 64]);
    let n = dir.join("c.nii");
    std::fs::write(&n, h).unwrap();
    assert_msg(
        &err(&n),
        &["c.nii: datatype:", "32 (complex)", "expected uint8"],
    );
}

#[test]
fn non_finite_floats_are_reported_and_mapped() {
    let dir = scratch("bad-nan");
    // NaN becomes the smallest finite sample; +Inf is clamped to f32::MAX (the
    // largest finite value of the stored type), each with a note.
    let vals = [
        1.5f32,
        f32::NAN,
        -2.0,
        f32::INFINITY,
        3.0,
        f32::NAN,
        0.0,
        7.0,
    ];
    let le: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
    let header =
        "NRRD0004\ntype: float\ndimension: 3\nsizes: 2 2 2\nendian: little\nencoding: raw\n\n";
    let p = nrrd_file(&dir, "n.nrrd", header, &le);
    let (v, notes) = std::panic::catch_unwind(|| io::read_volume(&p))
        .expect("no panic")
        .expect("non-finite floats load");
    assert_eq!(
        values(&v),
        vec![1.5, -2.0, -2.0, f32::MAX, 3.0, -2.0, 0.0, 7.0]
    );
    assert_eq!(v.range(), (-2.0, f32::MAX));
    assert!(
        notes.iter().any(|n| n.contains("2 NaN samples")
            && n.contains("replaced by -2")
            && n.contains("smallest finite")),
        "{notes:?}"
    );
    assert!(
        notes.iter().any(|n| n.contains("clamped to ±3.4028235e38")),
        "{notes:?}"
    );
    // +Inf and -Inf together clamp to ±f32::MAX, whose span no f32 holds: refused
    // by name, never loaded as a wrong range.
    let vals = [
        1.5f32,
        f32::NEG_INFINITY,
        -2.0,
        f32::INFINITY,
        3.0,
        0.0,
        0.0,
        7.0,
    ];
    let le: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
    let p = nrrd_file(&dir, "pm.nrrd", header, &le);
    assert_msg(&err(&p), &["pm.nrrd", "overflows"]);
}

#[test]
fn zero_and_too_small_dims() {
    let dir = scratch("bad-zero");
    let p = nrrd_file(
        &dir,
        "z.nrrd",
        "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 4 0 4\nencoding: raw\n\n",
        b"",
    );
    assert_msg(
        &err(&p),
        &["z.nrrd: sizes:", "contain 0", "at least 2 samples"],
    );
    let p = nrrd_file(
        &dir,
        "one.nrrd",
        "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 4 1 4\nencoding: raw\n\n",
        &[0; 16],
    );
    assert_msg(
        &err(&p),
        &["one.nrrd: dims:", "at least 2 samples per axis"],
    );
    let m = dir.join("neg.mha");
    std::fs::write(
        &m,
        "NDims = 3\nDimSize = 4 -3 4\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n",
    )
    .unwrap();
    assert_msg(
        &err(&m),
        &["neg.mha: DimSize:", "`-3` is not a valid number"],
    );
}

#[test]
fn absurd_dims_are_refused_before_allocating() {
    let dir = scratch("bad-huge");
    // 4000^3 doubles: 512 GB, under MAX_SAMPLES but far beyond any test machine's
    // memory. A reader that allocated first would abort the test process.
    for (name, header) in [
        (
            "h.nrrd",
            "NRRD0004\ntype: double\ndimension: 3\nsizes: 4000 4000 4000\nendian: little\nencoding: gzip\n\n",
        ),
        (
            "h.mha",
            "NDims = 3\nDimSize = 4000 4000 4000\nElementType = MET_DOUBLE\nCompressedData = True\nElementDataFile = LOCAL\n",
        ),
    ] {
        let p = nrrd_file(&dir, name, header, &[0x78, 0x9c, 0, 0]);
        assert_msg(
            &err(&p),
            &[
                name,
                "dims:",
                "MiB",
                "available",
                "refusing before allocating",
            ],
        );
    }
    // Beyond MAX_SAMPLES.
    let p = nrrd_file(
        &dir,
        "x.nrrd",
        "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 100000 100000 100000\nencoding: raw\n\n",
        b"",
    );
    assert_msg(&err(&p), &["x.nrrd: dims:", "more than"]);
    // Overflowing usize.
    let p = nrrd_file(
        &dir,
        "o.nrrd",
        "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 18446744073709551615 4 4\nencoding: raw\n\n",
        b"",
    );
    let e = err(&p);
    assert!(e.contains("o.nrrd: "), "{e}");
}

#[test]
fn empty_files() {
    let dir = scratch("bad-empty");
    for name in ["e.nrrd", "e.nii", "e.mha", "e.tif", "e.unknown"] {
        let p = dir.join(name);
        std::fs::write(&p, b"").unwrap();
        assert_msg(&err(&p), &[name, "empty"]);
    }
}

#[test]
fn unknown_format_and_missing_file() {
    let dir = scratch("bad-format");
    let p = dir.join("notes.txt");
    std::fs::write(&p, "hello").unwrap();
    assert_msg(
        &err(&p),
        &["notes.txt: format:", "unknown file format", "expected NRRD"],
    );
    assert_msg(
        &err(&dir.join("absent.nrrd")),
        &["absent.nrrd", "No such file"],
    );
    let p = dir.join("fake.tif");
    std::fs::write(&p, b"II*\0garbage").unwrap();
    assert_msg(&err(&p), &["fake.tif: page 0:"]);
    let p = dir.join("fake.nii.gz");
    std::fs::write(&p, [0x1f, 0x8b, 8, 0, 1, 2, 3]).unwrap();
    let e = err(&p);
    assert!(e.contains("fake.nii.gz"), "{e}");
}

#[test]
fn colormap_with_no_points() {
    let dir = scratch("bad-tf");
    let cases: [(&str, &[u8], &[&str]); 5] = [
        ("empty.csv", b"", &["empty.csv: colormap:", "no points"]),
        (
            "comments.csv",
            b"# only a comment\n\n",
            &["comments.csv: control points:", "no points"],
        ),
        (
            "none.json",
            br#"[{"Name":"x","RGBPoints":[]}]"#,
            &["none.json: RGBPoints:", "no points"],
        ),
        ("none.lut", b"* no rows\n", &["none.lut: lut:", "no points"]),
        (
            "short.lut",
            &[7u8; 100],
            &["short.lut: lut:", "expected 768 bytes"],
        ),
    ];
    for (name, bytes, parts) in cases {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        let spec = p.to_string_lossy().to_string();
        let r = std::panic::catch_unwind(|| colormap::load_colormap(&spec, (0.0, 1.0), 64, None))
            .expect("no panic");
        assert_msg(&r.unwrap_err().to_string(), parts);
    }
}

fn cli(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_sparsevol"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn cli_exits_non_zero_with_the_message() {
    let dir = scratch("bad-cli");
    let p = nrrd_file(&dir, "t.nrrd", H8, &[0u8; 10]);
    let (ok, stderr) = cli(&["info", "--input", p.to_str().unwrap()]);
    assert!(!ok, "exit status was success");
    assert_msg(&stderr, &["error:", "t.nrrd: data:", "file truncated"]);
    assert!(!stderr.contains("panicked"), "{stderr}");
    let good = dir.join("g.nrrd");
    nrrd::write(&good, &generated("u8"), false).unwrap();
    let (ok, stderr) = cli(&[
        "convert",
        "--input",
        good.to_str().unwrap(),
        "--out",
        "x.png",
    ]);
    assert!(!ok);
    assert_msg(
        &stderr,
        &["x.png", "expected a name ending in .nrrd or .mha"],
    );
}

#[test]
fn cli_convert_round_trip() {
    let dir = scratch("cli-convert");
    let src = dir.join("src.nrrd");
    let v = generated("f32");
    nrrd::write(&src, &v, false).unwrap();
    for (out, gzip) in [("a.nrrd", true), ("b.mha", true), ("c.nrrd", false)] {
        let o = dir.join(out);
        let mut args = vec![
            "convert",
            "--input",
            src.to_str().unwrap(),
            "--out",
            o.to_str().unwrap(),
        ];
        if gzip {
            args.push("--gzip");
        }
        let (ok, stderr) = cli(&args);
        assert!(ok, "{stderr}");
        common::assert_same(&v, &io::read_volume(&o).unwrap().0);
    }
}

/// Regression (found by `cargo fuzz run read_volume` in 5 s): a mutated copy of
/// stardist's mask3d.tif whose later IFD has a tag count that made the `tiff`
/// decoder allocate 44 GB before reading (we had lifted its limits); now an error.
#[test]
fn tiff_tag_with_absurd_count() {
    let p =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fuzz-tiff-huge-tag-count.tif");
    let e = err(&p);
    assert!(e.contains("fuzz-tiff-huge-tag-count.tif: page "), "{e}");
}
