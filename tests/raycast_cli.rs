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
