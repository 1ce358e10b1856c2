//! `sparsevol raycast` end to end on a small built-in data set: JSON keys, PNG output,
//! the Table 4.1 row, and errors on bad flags.

mod common;

use common::sparsevol;

const SMALL: [&str; 6] = ["--dataset", "peak", "--scale", "0.125", "--size", "40x30"];

#[test]
fn json_has_the_promised_keys_and_the_png_is_written() {
    let dir = std::env::temp_dir().join(format!("sparsevol-raycast-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let png = dir.join("peak.png");
    let mut args = vec!["raycast"];
    args.extend(SMALL);
    args.extend([
        "--mode",
        "adaptive",
        "--json",
        "--out",
        png.to_str().unwrap(),
    ]);
    let out = sparsevol(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in [
        "mode",
        "width",
        "height",
        "evaluations",
        "evaluations_per_ray",
        "ms",
        "image",
    ] {
        assert!(v.get(key).is_some(), "missing {key}: {v}");
    }
    assert_eq!(v["mode"], "adaptive");
    assert_eq!(
        (v["width"].as_u64(), v["height"].as_u64()),
        (Some(40), Some(30))
    );
    assert!(v["evaluations"].as_u64().unwrap() > 0);
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (40, 30));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn compare_prints_the_table_row() {
    let mut args = vec!["raycast"];
    args.extend(SMALL);
    args.extend(["--compare", "--skip"]);
    let out = sparsevol(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("| fps standard | fps adaptive | reduction of evaluations | PSNR |"));
    assert!(
        text.lines()
            .any(|l| l.starts_with("| peak |") && l.ends_with("dB |")),
        "{text}"
    );
    assert!(text.contains("skip:"), "{text}");
}

#[test]
fn bad_flags_are_explained() {
    for (flag, value, needle) in [
        ("--size", "0x10", "--size"),
        ("--camera", "1,2", "camera"),
        ("--background", "2,0,0", "--background"),
        ("--ctol=-1", "", "ctol"),
    ] {
        let mut args = vec!["raycast"];
        args.extend(["--dataset", "peak", "--scale", "0.125"]);
        args.push(flag);
        if !value.is_empty() {
            args.push(value);
        }
        let out = sparsevol(&args);
        assert!(!out.status.success(), "{flag} {value} was accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{flag}: {err}");
    }
}

/// With --skip a chunked source (sparse-tubes at 256³, 64 chunks) is read lazily:
/// fewer chunks held whole than it has, and the picture is the one of the volume read whole
/// (without --skip; --alpha-thres 0 makes skipping exact up to sample placement).
#[test]
fn skipping_reads_a_chunked_source_lazily_and_draws_the_whole_one() {
    let dir = common::scratch("raycast-chunked");
    let (lazy, whole) = (dir.join("lazy.png"), dir.join("whole.png"));
    let scene = [
        "raycast",
        "--dataset",
        "sparse-tubes",
        "--scale",
        "0.5",
        "--size",
        "64x48",
        "--mode",
        "standard",
        "--early-termination",
        "0",
        "--alpha-thres",
        "0",
        "--json",
        "--out",
    ];
    let run = |out: &std::path::Path, extra: &[&str]| -> serde_json::Value {
        let mut a = scene.to_vec();
        a.push(out.to_str().unwrap());
        a.extend(extra);
        let o = sparsevol(&a);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).expect("JSON on stdout")
    };
    let j = run(&lazy, &["--skip"]);
    let c = &j["chunks"];
    let (held, total) = (c["chunks_resident"].as_u64(), c["chunks_total"].as_u64());
    assert_eq!(total, Some(64), "{j}");
    // Whole chunks held; the others are absent or held by their faces only.
    assert!(held.is_some_and(|r| r > 0 && r < 64), "{j}");
    assert!(
        c["resident_bytes"].as_u64() < c["volume_bytes"].as_u64(),
        "{j}"
    );
    let w = run(&whole, &[]);
    assert!(
        w["chunks"].is_null(),
        "without --skip the source is read whole: {w}"
    );
    let (a, b) = (
        image::open(&lazy).unwrap().to_rgba8(),
        image::open(&whole).unwrap().to_rgba8(),
    );
    assert!(
        a.pixels().any(|p| p.0[..3].iter().any(|&v| v > 40)),
        "blank"
    );
    let db = sparsevol::core::metrics::psnr(&a, &b).unwrap();
    assert!(db >= 55.0, "{db:.1} dB against the volume read whole");
    std::fs::remove_dir_all(&dir).ok();
}
