//! `--shade` end to end on lavapipe (validation on): `render --shade` matches
//! `raycast --shade`, differs from the unshaded picture and keeps a ghost margin in the
//! atlas (more bytes); projections and out-of-range coefficients are refused clearly.

mod common;

use common::sparsevol;

fn tmp(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("sparsevol-shade-{}-{name}", std::process::id()))
}

const SCENE: [&str; 8] = [
    "--dataset",
    "molecule",
    "--scale",
    "0.2",
    "--size",
    "96x80",
    "--camera",
    "40,15,1.5",
];

fn ok(o: &std::process::Output, what: &str) -> serde_json::Value {
    assert!(
        o.status.success(),
        "{what} failed (is lavapipe installed?):\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("JSON on stdout")
}

fn refused(args: &[&str], needle: &str) {
    let o = sparsevol(args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{args:?} was accepted");
    assert!(err.contains(needle), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
}

#[test]
fn shaded_render_matches_shaded_raycast_and_costs_ghost_bytes() {
    let (lit, flat) = (tmp("lit.png"), tmp("flat.png"));
    let mut runs = Vec::new();
    for (out, shade) in [(&lit, true), (&flat, false)] {
        let mut a: Vec<&str> = vec!["render", "--validation", "--json", "--slices", "400"];
        a.extend(SCENE);
        if shade {
            a.push("--shade");
        }
        a.extend(["--out", out.to_str().unwrap()]);
        runs.push(ok(&sparsevol(&a), "render"));
    }
    let (l, f) = (&runs[0], &runs[1]);
    assert_eq!(l["atlas"]["ghost_margin"], 1, "{l}");
    assert_eq!(f["atlas"]["ghost_margin"], 0, "{f}");
    assert!(l["shade"].is_object() && f["shade"].is_null());
    assert_eq!(
        l["bricks"], f["bricks"],
        "shading must not change the bricks"
    );
    let (lb, fb) = (
        l["atlas"]["bytes"].as_u64().unwrap(),
        f["atlas"]["bytes"].as_u64().unwrap(),
    );
    eprintln!("atlas bytes: {fb} without, {lb} with the ghost margin");
    assert!(lb > fb, "{lb} <= {fb}");
    let mut r: Vec<&str> = vec![
        "raycast",
        "--json",
        "--shade",
        "--mode",
        "standard",
        "--step",
        "0.1",
        "--skip",
        "--early-termination",
        "0",
    ];
    r.extend(SCENE);
    r.extend(["--against", lit.to_str().unwrap()]);
    let j = ok(&sparsevol(&r), "raycast --shade");
    let lit_db = j["against"]["psnr_db"].as_f64().unwrap_or(f64::INFINITY);
    r.remove(2); // the same run without --shade, against the shaded picture
    let j = ok(&sparsevol(&r), "raycast");
    let flat_db = j["against"]["psnr_db"].as_f64().unwrap_or(f64::INFINITY);
    eprintln!("shaded render vs raycast: {lit_db:.1} dB shaded, {flat_db:.1} dB unshaded");
    assert!(lit_db >= 45.0, "{lit_db:.1} dB");
    assert!(flat_db < lit_db - 10.0, "{flat_db:.1} dB");
    std::fs::remove_file(&lit).ok();
    std::fs::remove_file(&flat).ok();
}

#[test]
fn shading_is_refused_for_projections_and_bad_coefficients() {
    let mut a: Vec<&str> = vec!["render", "--shade", "--blend", "mip"];
    a.extend(SCENE);
    refused(&a, "--shade applies to --blend composite only");
    let mut r: Vec<&str> = vec!["raycast", "--shade", "--blend", "minip"];
    r.extend(SCENE);
    refused(&r, "--shade applies to --blend composite only");
    refused(&["render", "--shade", "--shininess", "0"], "1..=256");
    refused(&["raycast", "--shade", "--ambient", "1.5"], "0..=1");
    // A coefficient without --shade is a mistake, not silently ignored.
    refused(&["render", "--diffuse", "0.5"], "--shade");
}
