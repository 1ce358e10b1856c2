//! `sparsevol render --turntable` end to end on lavapipe (validation on): N PNGs, the
//! cameras' sidecar, the GIF; frame 0 is `render`'s picture at the same camera, the
//! frames differ, orbiting uploads nothing. Also `--blend` on both paths.

mod common;

use common::sparsevol;

use std::path::Path;

fn tmp(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("sparsevol-tt-{}-{name}", std::process::id()))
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

fn ok(o: &std::process::Output, what: &str) {
    assert!(
        o.status.success(),
        "{what} failed (is lavapipe installed?):\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn png(p: &Path) -> image::RgbaImage {
    image::open(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .to_rgba8()
}

#[test]
fn turntable_writes_frames_sidecar_and_gif_and_frame_0_is_the_still() {
    let dir = tmp("turntable");
    let still = tmp("still.png");
    let mut a: Vec<&str> = vec![
        "render",
        "--validation",
        "--json",
        "--turntable",
        "4",
        "--gif",
    ];
    a.extend(SCENE);
    a.extend(["--slices", "64", "--out", dir.to_str().unwrap()]);
    let o = sparsevol(&a);
    ok(&o, "render --turntable");
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON on stdout");
    let mut b: Vec<&str> = vec!["render", "--validation"];
    b.extend(SCENE);
    b.extend(["--slices", "64", "--out", still.to_str().unwrap()]);
    ok(&sparsevol(&b), "render");

    let frames: Vec<image::RgbaImage> = (0..4)
        .map(|i| png(&dir.join(format!("frame_{i:04}.png"))))
        .collect();
    assert!(!dir.join("frame_0004.png").exists());
    // Compared as booleans: a failing image comparison would print every pixel.
    assert!(
        frames[0] == png(&still),
        "frame 0 differs from `render` at --camera"
    );
    for i in 1..4 {
        assert!(
            frames[i] != frames[i - 1],
            "frames {} and {i} are equal",
            i - 1
        );
    }

    let side: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("frames.json")).expect("frames.json"))
            .expect("sidecar JSON");
    assert_eq!(side, j["turntable"], "stdout and sidecar disagree");
    let cams = side["cameras"].as_array().expect("cameras");
    assert_eq!(cams.len(), 4);
    for (i, c) in cams.iter().enumerate() {
        let az = c["azimuth_deg"].as_f64().unwrap();
        assert!((az - (40.0 + 90.0 * i as f64)).abs() < 1e-3, "{c}");
        assert_eq!(c["elevation_deg"].as_f64().unwrap(), 15.0);
        assert_eq!(c["file"], format!("frame_{i:04}.png"));
        assert_eq!(c["eye"].as_array().map(Vec::len), Some(3));
        // Upload once, draw N times.
        assert_eq!(c["upload_bytes"].as_u64(), Some(0), "{c}");
    }
    assert!(j["upload_bytes"].as_u64().unwrap() > 0);

    use image::AnimationDecoder;
    let gif = std::io::BufReader::new(std::fs::File::open(dir.join("turntable.gif")).unwrap());
    let n = image::codecs::gif::GifDecoder::new(gif)
        .expect("GIF")
        .into_frames()
        .count();
    assert_eq!(n, 4);
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_file(&still).ok();
}

/// A chunked source (sparse-tubes at 512³, 512 chunks) turns as `render` draws it: only
/// the chunks the colormap needs are read, and frame 0 is the still.
#[test]
fn a_chunked_source_turns_lazily_and_frame_0_is_the_still() {
    let dir = tmp("turntable-chunked");
    let still = tmp("still-chunked.png");
    let scene = [
        "--dataset",
        "sparse-tubes",
        "--size",
        "96x80",
        "--camera",
        "40,15,1.5",
        "--slices",
        "64",
    ];
    let mut a: Vec<&str> = vec!["render", "--validation", "--json", "--turntable", "2"];
    a.extend(scene);
    a.extend(["--out", dir.to_str().unwrap()]);
    let o = sparsevol(&a);
    ok(&o, "render --turntable of a chunked source");
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON on stdout");
    let mut b: Vec<&str> = vec!["render", "--validation"];
    b.extend(scene);
    b.extend(["--out", still.to_str().unwrap()]);
    ok(&sparsevol(&b), "render");
    let first = png(&dir.join("frame_0000.png"));
    // Compared as booleans: a failing image comparison would print every pixel.
    assert!(first == png(&still), "frame 0 differs from `render`");
    assert!(first.pixels().any(|p| p.0[..3].iter().any(|&c| c > 40)));
    assert!(
        first != png(&dir.join("frame_0001.png")),
        "frame 1 is frame 0"
    );
    let c = &j["chunks"];
    let (read, total) = (c["chunks_read"].as_u64(), c["chunks_total"].as_u64());
    assert_eq!(total, Some(512), "{j}");
    assert!(read.is_some_and(|r| r > 0 && r < 512), "{j}");
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_file(&still).ok();
}

#[test]
fn blend_modes_on_both_paths_agree_and_differ_from_composite() {
    let mut pngs = Vec::new();
    for blend in ["composite", "mip", "minip"] {
        let gpu = tmp(&format!("{blend}.png"));
        let mut a: Vec<&str> = vec!["render", "--validation", "--blend", blend];
        a.extend(SCENE);
        a.extend(["--slices", "400", "--out", gpu.to_str().unwrap()]);
        ok(&sparsevol(&a), "render --blend");
        let mut r: Vec<&str> = vec![
            "raycast", "--json", "--mode", "standard", "--step", "0.1", "--blend", blend,
        ];
        r.extend(SCENE);
        r.extend(["--against", gpu.to_str().unwrap()]);
        if blend == "composite" {
            // The GPU path drops cells below the threshold; skip them here too.
            r.extend(["--skip", "--early-termination", "0"]);
        }
        let o = sparsevol(&r);
        ok(&o, "raycast --blend");
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
        // Identical images have an infinite PSNR, which JSON writes as null (minIP
        // of the molecule: every ray meets empty space, so both show the background).
        let p = j["against"]["psnr_db"].as_f64().unwrap_or(f64::INFINITY);
        assert!(j["against"].is_object(), "{j}");
        eprintln!("{blend}: render vs raycast {p:.1} dB");
        assert!(p >= 40.0, "{blend}: {p:.1} dB");
        pngs.push(png(&gpu));
        std::fs::remove_file(&gpu).ok();
    }
    assert_ne!(pngs[0], pngs[1], "MIP equals composite");
    assert_ne!(pngs[1], pngs[2], "MIP equals minIP");
}
