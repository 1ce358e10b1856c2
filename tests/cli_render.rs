//! `sparsevol render` and `stats` end to end on lavapipe: JSON keys, the PNG, and clear
//! errors with a non-zero exit for bad input.

mod common;

use common::sparsevol;

fn tmp(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("sparsevol-cli-{}-{name}", std::process::id()))
}

#[test]
fn render_writes_the_png_and_reports_json() {
    let out = tmp("molecule.png");
    let o = sparsevol(&[
        "render",
        "--dataset",
        "molecule",
        "--scale",
        "0.2",
        "--size",
        "96x80",
        "--slices",
        "64",
        "--frames",
        "3",
        "--validation",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success(),
        "render failed (is lavapipe installed? apt-get install mesa-vulkan-drivers libvulkan1 vulkan-validationlayers):\n{stderr}"
    );
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON on stdout");
    for key in [
        "image",
        "width",
        "height",
        "method",
        "device",
        "bricks",
        "slices",
        "polygons",
        "upload_bytes",
    ] {
        assert!(!j[key].is_null(), "missing `{key}` in {j}");
    }
    for key in [
        "prepare",
        "upload",
        "slice",
        "draw",
        "readback",
        "frame_median",
    ] {
        assert!(
            j["timings_ms"][key].as_f64().is_some(),
            "missing timings_ms.{key}"
        );
    }
    assert_eq!(
        (j["width"].as_u64(), j["height"].as_u64()),
        (Some(96), Some(80))
    );
    assert!(j["bricks"].as_u64().unwrap() > 1 && j["polygons"].as_u64().unwrap() > 0);
    let img = image::open(&out).expect("a PNG").to_rgba8();
    assert_eq!(img.dimensions(), (96, 80));
    assert!(
        img.pixels().any(|p| p[0] > 10 || p[1] > 10 || p[2] > 10),
        "the image is black"
    );
    std::fs::remove_file(out).ok();
}

#[test]
fn frames_and_orbit_keep_the_requested_camera_and_upload_nothing_per_frame() {
    let run = |name: &str, extra: &[&str]| {
        let out = tmp(name);
        let mut args = vec![
            "render",
            "--dataset",
            "molecule",
            "--scale",
            "0.15",
            "--size",
            "64x56",
            "--slices",
            "48",
            "--validation",
            "--json",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let o = sparsevol(&args);
        assert!(
            o.status.success(),
            "render failed:\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON on stdout");
        let img = image::open(&out).expect("a PNG").to_rgba8();
        std::fs::remove_file(out).ok();
        (j, img)
    };
    let (_, one) = run("one.png", &["--frames", "1"]);
    let (j, turned) = run("turned.png", &["--frames", "4", "--orbit", "15"]);
    assert!(
        one == turned,
        "--frames 4 --orbit 15 wrote another camera's picture"
    );
    let per_frame = j["frame_upload_bytes"]
        .as_array()
        .expect("frame_upload_bytes");
    assert_eq!(per_frame.len(), 4);
    assert!(
        per_frame.iter().all(|b| b.as_u64() == Some(0)),
        "{per_frame:?}"
    );
    let m = &j["memory"];
    for key in ["atlas", "colormap", "staging", "vertex", "target", "total"] {
        assert!(m[key].as_u64().is_some(), "missing memory.{key} in {m}");
    }
    let parts: u64 = ["atlas", "colormap", "staging", "vertex", "target", "other"]
        .iter()
        .map(|k| m[*k].as_u64().unwrap_or(0))
        .sum();
    assert_eq!(parts, m["total"].as_u64().unwrap(), "{m}");
    assert!(m["atlas"].as_u64().unwrap() > 0);
    // Staging is allocated while the set uploads and released once it finished.
    assert_eq!(m["staging"].as_u64(), Some(0), "{m}");
    let peak = j["staging_peak_bytes"]
        .as_u64()
        .expect("staging_peak_bytes");
    let bytes = j["upload_bytes"].as_u64().expect("upload_bytes");
    assert!(
        peak > 0 && peak >= bytes.min(8 << 20),
        "peak {peak}, bytes {bytes}"
    );
}

#[test]
fn bad_render_input_is_a_clear_error() {
    for (args, needle) in [
        (
            &[
                "render",
                "--dataset",
                "molecule",
                "--scale",
                "0.1",
                "--size",
                "0x10",
            ][..],
            "--size",
        ),
        (
            &[
                "render",
                "--dataset",
                "molecule",
                "--scale",
                "0.1",
                "--size",
                "big",
            ][..],
            "--size",
        ),
        (
            &[
                "render",
                "--dataset",
                "molecule",
                "--scale",
                "0.1",
                "--slices",
                "0",
            ][..],
            "--slices",
        ),
        (
            &[
                "render",
                "--dataset",
                "molecule",
                "--scale",
                "0.1",
                "--device",
                "no-such-gpu",
            ][..],
            "no-such-gpu",
        ),
        (
            &[
                "render",
                "--dataset",
                "molecule",
                "--scale",
                "0.1",
                "--background",
                "1,2",
            ][..],
            "--background",
        ),
        (&["render", "--dataset", "nosuch"][..], "dataset"),
        (
            &[
                "stats",
                "--dataset",
                "molecule",
                "--scale",
                "0.1",
                "--method",
                "quadtree",
            ][..],
            "quadtree",
        ),
        (
            &[
                "stats",
                "--dataset",
                "molecule",
                "--scale",
                "0.1",
                "--leaf-size",
                "12",
                "--method",
                "octree",
            ][..],
            "power of two",
        ),
    ] {
        let o = sparsevol(args);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(
            stderr.contains(needle),
            "{args:?}: `{needle}` not in: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
    }
}

#[test]
fn transparent_colormap_renders_the_background() {
    let tf = tmp("clear.csv");
    std::fs::write(&tf, "0,1,1,1,0\n255,1,1,1,0\n").unwrap();
    let out = tmp("clear.png");
    let o = sparsevol(&[
        "render",
        "--dataset",
        "molecule",
        "--scale",
        "0.2",
        "--size",
        "40x30",
        "--slices",
        "32",
        "--background",
        "0.2,0.4,0.6",
        "--tf",
        tf.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let img = image::open(&out).unwrap().to_rgba8();
    let want = [51u8, 102, 153];
    assert!(
        img.pixels()
            .all(|p| p[0] == want[0] && p[1] == want[1] && p[2] == want[2]),
        "{:?}",
        img.get_pixel(0, 0)
    );
    std::fs::remove_file(out).ok();
    std::fs::remove_file(tf).ok();
}

#[test]
fn stats_json_has_the_reported_keys() {
    let o = sparsevol(&[
        "stats",
        "--dataset",
        "neurons",
        "--scale",
        "0.2",
        "--json",
        "--slices",
        "100",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for key in [
        "dataset",
        "dims",
        "method",
        "levels",
        "bricks",
        "relevant_cells",
        "covered_cells",
        "covered_fraction",
        "uncovered_relevant_cells",
        "irrelevant_covered_cells",
    ] {
        assert!(!j[key].is_null(), "missing {key}");
    }
    for key in ["count", "dims", "bytes", "occupancy"] {
        assert!(!j["atlas"][key].is_null(), "missing atlas.{key}");
    }
    for key in ["pyramid", "relevance", "cluster", "pack", "slice"] {
        assert!(
            j["timings_ms"][key].as_f64().is_some(),
            "missing timings_ms.{key}"
        );
    }
    for key in ["slices", "polygons", "vertices"] {
        assert!(j["slice"][key].as_u64().is_some(), "missing slice.{key}");
    }
    assert_eq!(j["uncovered_relevant_cells"].as_u64(), Some(0));
    assert!(j["relevant_cells"].as_u64().unwrap() > 0);
}
