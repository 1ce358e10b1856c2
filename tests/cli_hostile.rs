//! Issue 12: hostile input and flags never panic (exit 101), hang, abort (a signal)
//! or give a silently wrong answer. One test per family of the issue, with the
//! reproduction from the issue (small inputs are fixtures in tests/fixtures/hostile,
//! written by its make.py; large ones are generated here), and a property test over
//! random flag values: the binary exits 0, 1 or 2 with one message, within a time
//! bound.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::scratch;
use proptest::prelude::*;

const BIN: &str = env!("CARGO_BIN_EXE_sparsevol");

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/hostile")
        .join(name)
}

/// What a run did.
#[derive(Debug)]
struct Run {
    code: Option<i32>,
    stdout: String,
    stderr: String,
    #[allow(dead_code)] // shown in failure messages (Debug)
    elapsed: Duration,
}

impl Run {
    /// Fails unless the run ended with `code`, within the time bound.
    fn expect(&self, code: i32) -> &Self {
        assert_eq!(self.code, Some(code), "{self:#?}");
        self
    }

    /// Fails unless stderr holds every part.
    fn says(&self, parts: &[&str]) -> &Self {
        for p in parts {
            assert!(self.stderr.contains(p), "`{p}` not in stderr: {self:#?}");
        }
        self
    }

    /// Fails unless the run is a well-formed failure: exit 1 or 2, exactly one
    /// `error:` line, no panic, no backtrace.
    fn one_error(&self) -> &Self {
        assert!(matches!(self.code, Some(1 | 2)), "{self:#?}");
        let errors = self
            .stderr
            .lines()
            .filter(|l| l.starts_with("error:"))
            .count();
        assert_eq!(errors, 1, "{self:#?}");
        assert!(!self.stderr.contains("panicked"), "{self:#?}");
        self
    }
}

/// Runs the binary with `args` and `env`, killing it after `limit`.
fn run_env(args: &[&str], env: &[(&str, &str)], limit: Duration) -> Run {
    let t = Instant::now();
    let mut cmd = Command::new(BIN);
    cmd.args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().expect("spawning sparsevol");
    // Drain the pipes on threads so that a chatty child cannot block.
    let mut out = child.stdout.take().expect("stdout piped");
    let mut err = child.stderr.take().expect("stderr piped");
    let out_t = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut out, &mut s).ok();
        s
    });
    let err_t = std::thread::spawn(move || {
        let mut s = Vec::new();
        std::io::Read::read_to_end(&mut err, &mut s).ok();
        String::from_utf8_lossy(&s).into_owned()
    });
    let status = loop {
        if let Some(s) = child.try_wait().expect("waiting") {
            break s;
        }
        if t.elapsed() > limit {
            child.kill().ok();
            child.wait().ok();
            panic!("sparsevol {args:?} ran longer than {limit:?} (hang)");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let run = Run {
        code: status.code(),
        stdout: out_t.join().unwrap_or_default(),
        stderr: err_t.join().unwrap_or_default(),
        elapsed: t.elapsed(),
    };
    assert!(
        run.code.is_some(),
        "sparsevol {args:?} was killed by a signal (abort?): {run:#?}"
    );
    assert_ne!(run.code, Some(101), "sparsevol {args:?} panicked: {run:#?}");
    run
}

fn run(args: &[&str]) -> Run {
    run_env(args, &[], Duration::from_secs(60))
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

const PEAK: [&str; 4] = ["--dataset", "peak", "--scale", "0.1"];

fn with<'a>(base: &[&'a str], more: &[&'a str]) -> Vec<&'a str> {
    base.iter().chain(more).copied().collect()
}

#[test]
fn family1_colormap_span_beyond_f32_is_an_error_not_a_panic() {
    let csv = fixture("span.csv");
    let args = with(&["stats"], &PEAK);
    run(&with(&args, &["--tf", s(&csv)]))
        .one_error()
        .expect(1)
        .says(&["span.csv", "overflows"]);
}

#[test]
fn family2_failed_writes_are_errors_and_keep_the_old_file() {
    let dir = scratch("hostile-writes");
    // /dev/full: every write fails with ENOSPC.
    let r = run(&with(
        &with(&["raycast"], &PEAK),
        &["--size", "16x16", "--out", "/dev/full"],
    ));
    r.one_error().says(&["/dev/full", "No space left"]);
    let full = dir.join("full.nrrd");
    std::fs::remove_file(&full).ok();
    std::os::unix::fs::symlink("/dev/full", &full).unwrap();
    run(&with(&with(&["convert"], &PEAK), &["--out", s(&full)]))
        .one_error()
        .says(&["No space left"]);
    run(&[
        "bench",
        "--datasets",
        "peak",
        "--scale",
        "0.1",
        "--methods",
        "full",
        "--repeat",
        "1",
        "--json",
        "/dev/full",
    ])
    .one_error()
    .says(&["/dev/full", "No space left"]);
    // A failed write (here: the target's directory is missing) names the target and
    // leaves the previous file alone; a successful one replaces it whole, and no
    // temporary file is left behind.
    let out = dir.join("v.nrrd");
    std::fs::write(&out, b"previous").unwrap();
    let missing = dir.join("no-such-dir").join("v.nrrd");
    run(&with(&with(&["convert"], &PEAK), &["--out", s(&missing)])).one_error();
    assert_eq!(std::fs::read(&out).unwrap(), b"previous");
    run(&with(&with(&["convert"], &PEAK), &["--out", s(&out)])).expect(0);
    assert!(std::fs::read(&out).unwrap().starts_with(b"NRRD0004"));
    let left: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(left.is_empty(), "temporary files left: {left:?}");
}

#[test]
fn family3_memory_gate_counts_the_pyramid_and_header_claims_are_checked_first() {
    let dir = scratch("hostile-memory");
    // A 128^3 u8 volume (2 MiB) would load under a 4 MiB limit, but its pyramid (4
    // bytes a cell, 8 MiB) does not fit: refused before its samples are read, naming
    // the pyramid.
    let raw = dir.join("v.raw");
    std::fs::write(&raw, vec![7u8; 128 * 128 * 128]).unwrap();
    let limit = [("SPARSEVOL_MAX_BYTES", "4194304")];
    let args = [
        "stats",
        "--raw",
        s(&raw),
        "--dims",
        "128,128,128",
        "--type",
        "u8",
    ];
    run_env(&args, &limit, Duration::from_secs(60))
        .one_error()
        .expect(1)
        .says(&[
            "loading and preparing 128x128x128 u8",
            "pyramid",
            "SPARSEVOL_MAX_BYTES",
            "refusing before allocating",
        ]);
    // `info` prepares nothing: the same volume loads under the same limit.
    let info = [
        "info",
        "--raw",
        s(&raw),
        "--dims",
        "128,128,128",
        "--type",
        "u8",
    ];
    run_env(&info, &limit, Duration::from_secs(60)).expect(0);
    // The same through gzip (a tiny file that declares a large volume).
    let gz = dir.join("zeros.raw.gz");
    {
        use std::io::Write;
        let f = std::fs::File::create(&gz).unwrap();
        let mut e = flate2::write::GzEncoder::new(f, flate2::Compression::fast());
        e.write_all(&vec![0u8; 128 * 128 * 128]).unwrap();
        e.finish().unwrap();
    }
    let args = [
        "stats",
        "--raw",
        s(&gz),
        "--dims",
        "128,128,128",
        "--type",
        "u8",
    ];
    run_env(&args, &limit, Duration::from_secs(60))
        .one_error()
        .says(&["pyramid"]);
    // The address-space limit (RLIMIT_AS, as `ulimit -v` sets it) is one of the
    // limits: a 64 MB volume whose preparation needs ~310 MiB under a 250 MB limit is
    // refused by name instead of aborting in the allocator.
    let big_raw = dir.join("v400.raw");
    std::fs::write(&big_raw, vec![7u8; 400 * 400 * 400]).unwrap();
    let t = Instant::now();
    let out = Command::new("sh")
        .arg("-c")
        .arg(format!(
            "ulimit -v 250000 && exec '{BIN}' stats --raw '{}' --dims 400,400,400 --type u8",
            big_raw.display()
        ))
        .output()
        .unwrap();
    let r = Run {
        code: out.status.code(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        elapsed: t.elapsed(),
    };
    r.one_error().says(&[
        "not enough memory",
        "RLIMIT_AS",
        "refusing before allocating",
    ]);
    std::fs::remove_file(&big_raw).ok();
    // A 352-byte NIfTI claiming 17.6 GB: refused by its length, before allocating,
    // even when the memory limit would allow it.
    let big = [("SPARSEVOL_MAX_BYTES", "1000000000000000")];
    run_env(
        &["info", "--input", s(&fixture("claims-17gb.nii"))],
        &big,
        Duration::from_secs(30),
    )
    .one_error()
    .says(&["claims-17gb.nii", "file truncated", "17576000000"]);
    // ImageJ says slices=5000000 but the file holds 3 pages: the volume is sized
    // from the pages (16x16x3), not the claim (which would need 1.2 GB).
    let r = run_env(
        &["info", "--input", s(&fixture("imagej-5000000-slices.tif"))],
        &[("SPARSEVOL_MAX_BYTES", "100000000")],
        Duration::from_secs(30),
    );
    r.expect(0).says(&["5000000 slices but the file holds 3"]);
    assert!(r.stdout.contains("[16, 16, 3]"), "{r:#?}");
}

#[test]
fn family3_memory_gate_counts_generation_and_preparation_of_built_in_data() {
    // brain at scale 0.5 is 375x248x50 u8: 4.65 MB of samples (5 MiB rounded up) and
    // 374·247·49 cells, whose tags the gate counts at 4 bytes (18 MiB), with the
    // generator's working memory (16 MiB), the pyramid and the workers' scratch. Under
    // 30 MB `stats` is refused before generating, naming every part; `info` (which
    // prepares nothing) generates the same volume under the same limit.
    let limit = [("SPARSEVOL_MAX_BYTES", "30000000")];
    let args = ["--dataset", "brain", "--scale", "0.5"];
    run_env(&with(&["stats"], &args), &limit, Duration::from_secs(60))
        .one_error()
        .expect(1)
        .says(&[
            "generating brain (375x248x50 u8) needs about",
            "samples 5 MiB",
            "generator 16 MiB",
            "pyramid ",
            "tags 18 MiB",
            "scratch ",
            "more than the 29 MiB available (SPARSEVOL_MAX_BYTES)",
            "refusing before allocating",
        ]);
    let r = run_env(&with(&["info"], &args), &limit, Duration::from_secs(60));
    r.expect(0);
    assert!(r.stdout.contains("[375, 248, 50]"), "{r:#?}");
}

#[test]
fn family4_unbounded_loops_and_sizes_are_refused() {
    let t = Duration::from_secs(30);
    let stats = with(&["stats"], &PEAK);
    for (extra, code, msg) in [
        (
            vec!["--max-extent", "2147483648"],
            2,
            "2147483648 is outside 2..=65536",
        ),
        (vec!["--slices", "4294967295"], 2, "is outside 1..=1048576"),
        // Within the parse range but beyond the volume's cap.
        (vec!["--slices", "1000000"], 1, "exceed the cap"),
        (
            vec!["--budget-mib", "17592186044416"],
            2,
            "is outside 1..=16777216",
        ),
    ] {
        run_env(&with(&stats, &extra), &[], t)
            .one_error()
            .expect(code)
            .says(&[msg]);
    }
    let rc = with(&with(&["raycast"], &PEAK), &["--size", "16x16"]);
    for flag in ["--step", "--initial-step", "--reference-step"] {
        run_env(&with(&rc, &[flag, "1e-30"]), &[], t)
            .one_error()
            .expect(2)
            .says(&["0.01..=1e6"]);
    }
    run_env(
        &["info", "--input", s(&fixture("lineskip-devzero.nhdr"))],
        &[],
        t,
    )
    .one_error()
    .says(&["/dev/zero", "not a regular file"]);
    // `line skip` over a regular file without newlines: capped, not read whole.
    let dir = scratch("hostile-lineskip");
    std::fs::write(dir.join("long.raw"), vec![b'x'; (1 << 20) + 100]).unwrap();
    let hdr = dir.join("long.nhdr");
    std::fs::write(
        &hdr,
        "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 4 4 4\nencoding: raw\nline skip: 1\n\
         data file: long.raw\n",
    )
    .unwrap();
    run_env(&["info", "--input", s(&hdr)], &[], t)
        .one_error()
        .says(&["line skip", "longer than"]);
    run_env(
        &[
            "bench",
            "--datasets",
            "peak",
            "--scale",
            "0.1",
            "--methods",
            "amr:2:0",
            "--repeat",
            "1",
        ],
        &[],
        t,
    )
    .one_error()
    .says(&["strategy `amr:2:0`", "η 2 is outside (0, 1]"]);
}

fn mkfifo(p: &Path) {
    std::fs::remove_file(p).ok();
    let ok = Command::new("mkfifo").arg(p).status().unwrap().success();
    assert!(ok, "mkfifo {}", p.display());
}

#[test]
fn family5_fifos_are_refused_without_hanging_and_raw_streams_from_them() {
    let dir = scratch("hostile-fifo");
    let fifo = dir.join("f.nrrd");
    mkfifo(&fifo);
    // Nobody writes: opening would block forever. Refused before opening.
    run_env(&["info", "--input", s(&fifo)], &[], Duration::from_secs(10))
        .one_error()
        .says(&["f.nrrd", "not a regular file", "save it to a file first"]);
    // A raw stream through a FIFO is read once, with its length checked.
    let raw = dir.join("r.raw");
    mkfifo(&raw);
    let writer = {
        let raw = raw.clone();
        std::thread::spawn(move || std::fs::write(&raw, vec![9u8; 4 * 4 * 4]))
    };
    let r = run_env(
        &["info", "--raw", s(&raw), "--dims", "4,4,4", "--type", "u8"],
        &[],
        Duration::from_secs(20),
    );
    writer.join().unwrap().unwrap();
    r.expect(0);
    assert!(
        r.stdout.contains("[4, 4, 4] u8") && r.stdout.contains("(9.0, 9.0)"),
        "{r:#?}"
    );
    std::fs::remove_file(&fifo).ok();
    std::fs::remove_file(&raw).ok();
}

#[test]
fn family6_values_beyond_f32_are_clamped_or_refused_never_silent() {
    let f = |n: &str| fixture(n);
    let raw = |name: &str, cmd: &str, extra: &[&str]| {
        let p = f(name);
        let mut a = vec![cmd, "--raw", s(&p), "--dims", "8,8,8", "--type", "f32"];
        a.extend_from_slice(extra);
        run(&a)
    };
    raw("range-overflow-f32.raw", "stats", &[])
        .one_error()
        .says(&["overflows", "rescale"]);
    raw("subnormal-f32.raw", "stats", &[])
        .one_error()
        .says(&["normal range"]);
    // NIfTI scl_slope 1e38: 63·1e38 is beyond f32, clamped to f32::MAX with a note
    // (it used to become the smallest sample).
    let r = run(&["info", "--input", s(&f("slope-1e38.nii"))]);
    r.expect(0).says(&["clamped to ±3.4028235e38"]);
    assert!(r.stdout.contains("3.4028235e38"), "{r:#?}");
    run(&["info", "--input", s(&f("inter-nan.nii"))])
        .expect(0)
        .says(&["scaling skipped"]);
    run(&["info", "--input", s(&f("f64-1e300.nii"))])
        .one_error()
        .says(&["overflows"]);
    for sp in ["1e18,1,1", "1e-30,1,1"] {
        raw(
            "constant-2p24-f32.raw",
            "raycast",
            &["--spacing", sp, "--size", "8x8"],
        )
        .one_error()
        .says(&["spacing.x", "rescale the unit"]);
    }
    run(&with(
        &with(&["raycast"], &PEAK),
        &["--size", "8x8", "--camera=30,20,1e-8"],
    ))
    .one_error()
    .expect(2)
    .says(&["degenerate"]);
    // A constant f32 volume at 2^24 (where lo + 1 == lo) renders on the CPU path.
    raw("constant-2p24-f32.raw", "raycast", &["--size", "8x8"]).expect(0);
}

#[test]
fn family6_extreme_but_accepted_spacing_renders_the_same_image() {
    // Spacing is a unit: the accepted extremes 1e-12 and 1e12 must give the image of
    // spacing 1 (not black).
    let dir = scratch("hostile-spacing");
    let mut bytes = Vec::new();
    for k in 0..16 {
        for j in 0..16 {
            for i in 0..16 {
                let d = ((i as f32 - 7.5).powi(2)
                    + (j as f32 - 7.5).powi(2)
                    + (k as f32 - 7.5).powi(2))
                .sqrt();
                bytes.push((255.0 * (1.0 - d / 13.0).max(0.0)) as u8);
            }
        }
    }
    let raw = dir.join("ball.raw");
    std::fs::write(&raw, bytes).unwrap();
    let reference = dir.join("ref.png");
    let base = [
        "raycast",
        "--raw",
        s(&raw),
        "--dims",
        "16,16,16",
        "--type",
        "u8",
        "--size",
        "24x24",
        "--tf",
        "viridis",
        "--opacity",
        "0:255:0.5",
    ];
    run(&with(
        &base,
        &["--spacing", "1,1,1", "--out", s(&reference)],
    ))
    .expect(0);
    let img = image::open(&reference).unwrap().to_rgba8();
    let lit = img
        .pixels()
        .filter(|p| p[0] > 16 || p[1] > 16 || p[2] > 16)
        .count();
    assert!(lit > 24, "the reference image is black ({lit} lit pixels)");
    for sp in ["1e-12,1e-12,1e-12", "1e12,1e12,1e12"] {
        let r = run(&with(
            &base,
            &["--spacing", sp, "--json", "--against", s(&reference)],
        ));
        r.expect(0);
        let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).expect("json");
        // PSNR is null when the images are identical (infinite).
        let psnr = v["against"]["psnr_db"].as_f64().unwrap_or(f64::INFINITY);
        let ssim = v["against"]["ssim"].as_f64().unwrap_or(0.0);
        assert!(
            psnr > 40.0 && ssim > 0.99,
            "spacing {sp}: PSNR {psnr} dB, SSIM {ssim} against spacing 1: {v}"
        );
    }
}

#[test]
fn family7_messages_name_the_problem_once_and_escape_controls() {
    let dir = scratch("hostile-messages");
    let missing = dir.join("does-not-exist.nrrd");
    let r = run(&["info", "--input", s(&missing)]);
    r.one_error().says(&["does-not-exist.nrrd"]);
    assert_eq!(r.stderr.matches("os error 2").count(), 1, "{r:#?}");
    let r = run(&["info", "--input", s(&fixture("control-bytes.nrrd"))]);
    r.one_error().says(&["\\u{1b}[31mred\\u{7}"]);
    assert!(
        !r.stderr.contains('\u{1b}') && !r.stderr.contains('\u{7}'),
        "{r:#?}"
    );
    run(&["info", "--input", s(&fixture("missing-datafile.nhdr"))])
        .one_error()
        .says(&["data file", "the header's data file", "missing.raw"]);
    let r = run(&["info", "--input", s(&fixture("truncated.tif"))]);
    r.one_error().says(&["truncated.tif", "truncated"]);
    assert!(!r.stderr.contains("fill whole buffer"), "{r:#?}");
    run(&["info", "--input", s(&fixture("dir-datafile.nhdr"))])
        .one_error()
        .says(&["is a directory"]);
    // A vector axis first is a 3-channel stack now (issue 13 item 4): `info` reads
    // channel 0 and says so.
    let r = run(&["info", "--input", s(&fixture("kinds-vector-first.nrrd"))]);
    r.expect(0);
    assert!(r.stderr.contains("3 channels: loaded channel 0"), "{r:#?}");
    // Negative numbers in --camera need no `=`.
    run(&with(
        &with(&["raycast"], &PEAK),
        &["--size", "8x8", "--camera", "-30,-20,1.6"],
    ))
    .expect(0);
    // --dims belongs to --raw.
    run(&[
        "info",
        "--input",
        s(&fixture("kinds-vector-first.nrrd")),
        "--dims",
        "1,2,3",
    ])
    .one_error()
    .says(&["--dims", "would be ignored"]);
}

/// Every numeric flag of every command, for the property tests.
const FLAGS: &[(&str, &str)] = &[
    ("stats", "--scale"),
    ("stats", "--seed"),
    ("stats", "--slices"),
    ("stats", "--repeat"),
    ("stats", "--alpha-thres"),
    ("stats", "--efficiency"),
    ("stats", "--min-extent"),
    ("stats", "--leaf-size"),
    ("stats", "--merge-ratio"),
    ("stats", "--max-extent"),
    ("stats", "--budget-mib"),
    ("stats", "--camera"),
    ("render", "--size"),
    ("render", "--slices"),
    ("render", "--slice-spacing"),
    ("render", "--frames"),
    ("render", "--camera"),
    ("render", "--background"),
    ("raycast", "--ctol"),
    ("raycast", "--step"),
    ("raycast", "--initial-step"),
    ("raycast", "--early-termination"),
    ("raycast", "--max-depth"),
    ("raycast", "--size"),
    ("raycast", "--camera"),
    ("raycast", "--background"),
    ("raycast", "--repeat"),
    ("raycast", "--reference-step"),
    ("raycast", "--skip-block"),
    ("bench", "--scale"),
    ("bench", "--repeat"),
];

/// Hostile numbers: extremes, specials, junk.
fn hostile_number() -> impl Strategy<Value = String> {
    prop_oneof![
        prop::sample::select(vec![
            "0",
            "-0",
            "-1",
            "1",
            "2",
            "nan",
            "NaN",
            "inf",
            "-inf",
            "1e-30",
            "1e30",
            "1e-45",
            "3.5e38",
            "4294967295",
            "4294967296",
            "18446744073709551615",
            "-9223372036854775808",
            "2147483648",
            "0x10",
            "",
            " ",
            "1,2",
            "1e",
            "--",
            "٣",
        ])
        .prop_map(str::to_string),
        any::<f64>().prop_map(|x| x.to_string()),
        any::<i64>().prop_map(|x| x.to_string()),
        (any::<f32>(), any::<f32>(), any::<f32>()).prop_map(|(a, b, c)| format!("{a},{b},{c}")),
        (any::<u32>(), any::<u32>()).prop_map(|(a, b)| format!("{a}x{b}")),
    ]
}

proptest::proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..Default::default() })]

    /// The parsing layer: a random value for a random flag, with a data source that
    /// does not exist (so nothing heavy runs): exit 1 or 2 with one message, quickly.
    #[test]
    fn random_flag_values_parse_or_fail_cleanly(
        flag in proptest::sample::select(FLAGS),
        value in hostile_number(),
    ) {
        let (cmd, name) = flag;
        let arg = format!("{name}={value}");
        let source = if cmd == "bench" { "--datasets" } else { "--dataset" };
        let r = run_env(
            &[cmd, source, "no-such-dataset", &arg],
            &[],
            Duration::from_secs(20),
        );
        r.one_error();
    }
}

/// Values that parse, within their ranges, drawn at random (the work they cause on
/// tiny data must stay bounded).
fn valid_value(name: &str) -> impl Strategy<Value = String> + use<> {
    let v: BoxedStrategy<String> = match name {
        "--step" | "--initial-step" => (0.01f64..8.0).prop_map(|x| x.to_string()).boxed(),
        "--ctol" => (1e-6f64..10.0).prop_map(|x| x.to_string()).boxed(),
        "--early-termination" => (0.0f64..0.999).prop_map(|x| x.to_string()).boxed(),
        "--max-depth" => (0u8..=24).prop_map(|x| x.to_string()).boxed(),
        "--camera" => (-720f32..720.0, -720f32..720.0, 0.01f32..1e4)
            .prop_map(|(a, e, d)| format!("{a},{e},{d}"))
            .boxed(),
        "--alpha-thres" => (0.0f64..0.999).prop_map(|x| x.to_string()).boxed(),
        "--efficiency" => (0.001f64..=1.0).prop_map(|x| x.to_string()).boxed(),
        "--min-extent" => (1u32..=4096).prop_map(|x| x.to_string()).boxed(),
        "--max-extent" => (2u32..=65536).prop_map(|x| x.to_string()).boxed(),
        "--budget-mib" => (1u64..=(1 << 24)).prop_map(|x| x.to_string()).boxed(),
        "--slices" => (1u32..=1 << 20).prop_map(|x| x.to_string()).boxed(),
        "--skip-block" => (1u32..=1024).prop_map(|x| x.to_string()).boxed(),
        _ => Just("1".to_string()).boxed(),
    };
    v
}

const WORK_FLAGS: &[(&str, &str)] = &[
    ("raycast", "--step"),
    ("raycast", "--initial-step"),
    ("raycast", "--ctol"),
    ("raycast", "--early-termination"),
    ("raycast", "--max-depth"),
    ("raycast", "--camera"),
    ("raycast", "--skip-block"),
    ("stats", "--camera"),
    ("stats", "--alpha-thres"),
    ("stats", "--efficiency"),
    ("stats", "--min-extent"),
    ("stats", "--max-extent"),
    ("stats", "--budget-mib"),
    ("stats", "--slices"),
];

proptest::proptest! {
    #![proptest_config(ProptestConfig { cases: 16, ..Default::default() })]

    /// Real work with random in-range values on tiny data: exit 0, or 1 with one
    /// message (e.g. a slice cap), never a panic, signal or hang.
    #[test]
    fn random_valid_flag_values_finish_in_bounded_time(
        (flag, value) in proptest::sample::select(WORK_FLAGS)
            .prop_flat_map(|f| (Just(f), valid_value(f.1))),
    ) {
        let (cmd, name) = flag;
        let arg = format!("{name}={value}");
        let mut args = vec![cmd, "--dataset", "peak", "--scale", "0.05", &arg];
        if cmd == "raycast" {
            args.extend_from_slice(&["--size", "12x12", "--skip"]);
        }
        let r = run_env(&args, &[], Duration::from_secs(60));
        if r.code != Some(0) {
            r.one_error();
        }
    }
}

#[test]
fn family2_and_6_render_reports_failed_writes_and_renders_a_constant_f32_volume() {
    // Needs Vulkan (lavapipe): without a device the render fails and so does this
    // test, with the device error in the message.
    let dir = scratch("hostile-render");
    let r = run(&with(
        &with(&["render"], &PEAK),
        &["--size", "32x32", "--slices", "64", "--out", "/dev/full"],
    ));
    r.one_error().says(&["/dev/full", "No space left"]);
    assert!(!r.stdout.contains("wrote"), "{r:#?}");
    // A constant f32 volume at 2^24, where lo + 1 == lo in f32: used to fail in
    // render only ("non-empty domain").
    let png = dir.join("c.png");
    let raw = fixture("constant-2p24-f32.raw");
    run(&[
        "render",
        "--raw",
        s(&raw),
        "--dims",
        "8,8,8",
        "--type",
        "f32",
        "--size",
        "32x32",
        "--slices",
        "64",
        "--out",
        s(&png),
    ])
    .expect(0);
    assert!(png.is_file());
}

#[test]
fn family2_a_closed_stdout_ends_quietly_not_with_a_panic() {
    // `sparsevol bench | head -1`: the reader goes away; the next println used to
    // panic (exit 101, "failed printing to stdout").
    use std::os::unix::process::ExitStatusExt;
    let mut child = Command::new(BIN)
        .args([
            "bench",
            "--datasets",
            "peak,peak,peak,peak",
            "--scale",
            "0.1",
            "--methods",
            "full,amr",
            "--repeat",
            "1",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(
        out.status.success() || out.status.signal() == Some(13),
        "expected exit 0 or SIGPIPE: {:?} {stderr}",
        out.status
    );
}
