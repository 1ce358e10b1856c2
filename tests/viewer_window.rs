//! `sparsevol view` through the real window path: Xvfb (`xvfb-run`), lavapipe's X11
//! surface, the swapchain, egui, validation on (any message fails the command, and so
//! the test). A script's screenshots must equal `sparsevol render` of the same source,
//! size, camera and colormap, before and after colormap edits and a resize.
#![cfg(feature = "viewer")]

use std::path::{Path, PathBuf};
use std::process::Command;

use sparsevol::core::metrics::psnr;

const SOURCE: [&str; 4] = ["--dataset", "molecule", "--scale", "0.25"];

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_sparsevol")
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sparsevol-view-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs `sparsevol view ARGS` under `xvfb-run` (fails clearly when it is missing).
fn view_under_xvfb(args: &[&str]) -> std::process::Output {
    let have = Command::new("sh")
        .args(["-c", "command -v xvfb-run"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        have,
        "xvfb-run is not installed (Debian: apt-get install xvfb); the viewer tests need it"
    );
    Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 1280x1024x24", bin(), "view"])
        .args(args)
        .output()
        .expect("xvfb-run runs")
}

/// Runs `view SOURCE --validation` under `script` (written into `d`) and asserts it
/// succeeded: the report's path and the standard error.
fn view_script(d: &Path, source: &[&str], script: &str) -> (PathBuf, String) {
    std::fs::write(d.join("s.txt"), script).unwrap();
    let report = d.join("r.json");
    let (s, r) = (d.join("s.txt"), report.clone());
    let mut args: Vec<&str> = source.to_vec();
    args.extend(["--validation", "--script", s.to_str().unwrap()]);
    args.extend(["--report", r.to_str().unwrap()]);
    let o = view_under_xvfb(&args);
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "view failed:\n{stderr}");
    (report, stderr)
}

/// `shot` is `render`'s picture `want` (≥ 40 dB) and not blank, so that the test can
/// fail on a wrong colormap.
fn assert_like_render(name: &str, shot: &image::RgbaImage, want: &image::RgbaImage) {
    let db = psnr(shot, want).unwrap();
    assert!(db >= 40.0, "{name}: {db:.1} dB against render");
    assert!(
        shot.pixels().any(|px| px.0[..3].iter().any(|&c| c > 40)),
        "{name} is black"
    );
}

fn render(out: &Path, size: &str, camera: &str, extra: &[&str]) -> image::RgbaImage {
    render_of(&SOURCE, out, size, camera, extra)
}

/// `sparsevol render` of `source` (as [`render`]).
fn render_of(
    source: &[&str],
    out: &Path,
    size: &str,
    camera: &str,
    extra: &[&str],
) -> image::RgbaImage {
    let o = Command::new(bin())
        .args(["render"])
        .args(source)
        .args([
            "--size",
            size,
            "--camera",
            camera,
            "--slices",
            "300",
            "--validation",
        ])
        .args(extra)
        .args(["--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "render failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    image::open(out).unwrap().to_rgba8()
}

#[test]
fn script_screenshots_equal_render_across_edits_and_resize() {
    let d = dir("psnr");
    let p = |n: &str| d.join(n).to_str().unwrap().to_string();
    let script = format!(
        "# the key test\n\
         size 320 240\n\
         camera 30 20 1.6\n\
         slices 300\n\
         wait 2\n\
         screenshot {a}\n\
         tf magma\n\
         opacity 40 255 0.7   # edits in a row coalesce\n\
         wait 1\n\
         screenshot {b}\n\
         alpha-thres 0.05\n\
         size 360 300\n\
         orbit 10 5\n\
         wait 3\n\
         screenshot {c}\n\
         quit\n",
        a = p("a.png"),
        b = p("b.png"),
        c = p("c.png")
    );
    let (report, stderr) = view_script(&d, &SOURCE, &script);
    assert!(
        !stderr.contains("vulkan: ["),
        "validation output:\n{stderr}"
    );

    let cases = [
        ("a.png", "320x240", "30,20,1.6", vec![]),
        (
            "b.png",
            "320x240",
            "30,20,1.6",
            vec!["--tf", "magma", "--opacity", "40:255:0.7"],
        ),
        (
            "c.png",
            "360x300",
            "40,25,1.6",
            vec![
                "--tf",
                "magma",
                "--opacity",
                "40:255:0.7",
                "--alpha-thres",
                "0.05",
            ],
        ),
    ];
    let mut shots = Vec::new();
    for (name, size, cam, extra) in &cases {
        let shot = image::open(d.join(name)).unwrap().to_rgba8();
        let (w, h) = size.split_once('x').unwrap();
        assert_eq!(
            (shot.width(), shot.height()),
            (w.parse().unwrap(), h.parse().unwrap()),
            "{name}: the screenshot has the window's size"
        );
        let want = render(&d.join(format!("ref-{name}")), size, cam, extra);
        assert_like_render(name, &shot, &want);
        shots.push(shot);
    }
    // The edits changed the picture (so equality above is not trivial).
    assert!(psnr(&shots[0], &shots[1]).unwrap() < 35.0);

    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    for key in [
        "device",
        "present_mode",
        "frames",
        "frame_ms",
        "edits",
        "edit_latency_ms",
    ] {
        assert!(rep.get(key).is_some(), "report lacks {key}: {rep}");
    }
    assert_eq!(rep["present_mode"], "fifo");
    assert!(rep["frames"].as_u64().unwrap() >= 6, "{rep}");
    assert!(rep["frame_ms"]["p50"].as_f64().unwrap() > 0.0);
    let edits = rep["edits"].as_array().unwrap();
    assert_eq!(edits.len(), 3, "tf, opacity, alpha-thres: {rep}");
    for e in edits {
        for key in ["command", "latency_ms", "rebrick_ms", "upload_ms", "bricks"] {
            assert!(e.get(key).is_some(), "edit lacks {key}: {e}");
        }
        assert!(e["latency_ms"].as_f64().unwrap() > 0.0, "{e}");
        assert!(e["bricks"].as_u64().unwrap() > 0, "{e}");
    }
    assert_eq!(edits[0]["command"], "tf magma");
    assert!(rep["edit_latency_ms"]["p95"].as_f64().unwrap() > 0.0);
    assert_eq!(rep["validation_messages"].as_array().unwrap().len(), 0);
    assert_eq!(rep["screenshots"].as_array().unwrap().len(), 3);
}

/// A chunked source is viewed as `render` reads it, chunk by chunk: the screenshots
/// before and after colormap edits equal `render` of the same source (which reads it
/// lazily too), and the session read only some of its chunks (sparse-tubes at 512³:
/// 512 chunks of 64³, about 340 of them needed).
#[test]
fn a_chunked_source_is_viewed_lazily_and_equals_render() {
    let d = dir("chunked");
    view_lazily_equals_render(&["--dataset", "sparse-tubes", "--scale", "1"], &d, 512);
}

/// The same through an OME-Zarr file (`convert` writes 64³ chunks and skips the empty
/// ones), read with zarrs.
#[test]
fn an_ome_zarr_file_is_viewed_lazily_and_equals_render() {
    let d = dir("zarr");
    let zarr = d.join("st.ome.zarr");
    let o = Command::new(bin())
        .args([
            "convert",
            "--dataset",
            "sparse-tubes",
            "--scale",
            "1",
            "--out",
        ])
        .arg(&zarr)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "convert failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    view_lazily_equals_render(&["--input", zarr.to_str().unwrap()], &d, 512);
}

/// Views `source` (`total` chunks) under a script with two colormaps and checks the
/// screenshots against `render`, and that some but not all chunks were read.
fn view_lazily_equals_render(source: &[&str], d: &Path, total: u64) {
    let p = |n: &str| d.join(n).to_str().unwrap().to_string();
    let script = format!(
        "size 320 240\n\
         camera 30 20 1.6\n\
         slices 300\n\
         wait 2\n\
         screenshot {a}\n\
         tf magma\n\
         opacity 20000 65535 0.9\n\
         wait 1\n\
         screenshot {b}\n\
         quit\n",
        a = p("a.png"),
        b = p("b.png"),
    );
    let (report, _) = view_script(d, source, &script);

    let cases: [(&str, Vec<&str>); 2] = [
        ("a.png", vec![]),
        (
            "b.png",
            vec!["--tf", "magma", "--opacity", "20000:65535:0.9"],
        ),
    ];
    let mut shots = Vec::new();
    for (name, extra) in &cases {
        let shot = image::open(d.join(name)).unwrap().to_rgba8();
        let want = render_of(
            source,
            &d.join(format!("ref-{name}")),
            "320x240",
            "30,20,1.6",
            extra,
        );
        assert_like_render(name, &shot, &want);
        shots.push(shot);
    }
    assert!(
        psnr(&shots[0], &shots[1]).unwrap() < 35.0,
        "the edit changed nothing"
    );
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let read = rep["chunks_read"]
        .as_u64()
        .expect("a chunked session counts its reads");
    assert!(
        (1..total).contains(&read),
        "{read} of {total} chunks read: {rep}"
    );
    for e in rep["edits"].as_array().unwrap() {
        assert!(e["error"].is_null(), "{e}");
        assert!(e["bricks"].as_u64().unwrap() > 0, "{e}");
    }
    assert_eq!(rep["validation_messages"].as_array().unwrap().len(), 0);
}

/// `blend` switches live: each screenshot equals `render --blend` of the same camera
/// (so the worker bricks with the mode's relevance and the scene draws the projection),
/// and the three modes give three different pictures.
#[test]
fn blend_switches_live_and_matches_render() {
    let d = dir("blend");
    let p = |n: &str| d.join(n).to_str().unwrap().to_string();
    let script = format!(
        "size 320 240\n\
         camera 30 20 1.6\n\
         slices 300\n\
         wait 2\n\
         screenshot {c}\n\
         blend mip\n\
         wait 1\n\
         screenshot {m}\n\
         blend minip\n\
         opacity 40 255 0.7\n\
         wait 1\n\
         screenshot {n}\n\
         blend composite\n\
         wait 1\n\
         screenshot {b}\n\
         quit\n",
        c = p("composite.png"),
        m = p("mip.png"),
        n = p("minip.png"),
        b = p("back.png"),
    );
    std::fs::write(d.join("s.txt"), script).unwrap();
    let report = d.join("r.json");
    let mut args: Vec<&str> = SOURCE.to_vec();
    let (s, r) = (p("s.txt"), report.to_str().unwrap().to_string());
    args.extend([
        "--slices",
        "300",
        "--validation",
        "--script",
        &s,
        "--report",
        &r,
    ]);
    let o = view_under_xvfb(&args);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "view failed:\n{stderr}");

    let cases: [(&str, Vec<&str>); 4] = [
        ("composite.png", vec![]),
        ("mip.png", vec!["--blend", "mip"]),
        (
            "minip.png",
            vec!["--blend", "minip", "--opacity", "40:255:0.7"],
        ),
        ("back.png", vec!["--opacity", "40:255:0.7"]),
    ];
    let mut shots = Vec::new();
    for (name, extra) in &cases {
        let shot = image::open(d.join(name)).unwrap().to_rgba8();
        let want = render(
            &d.join(format!("ref-{name}")),
            "320x240",
            "30,20,1.6",
            extra,
        );
        let db = psnr(&shot, &want).unwrap();
        eprintln!("{name}: {db:.1} dB against render {extra:?}");
        assert!(db >= 40.0, "{name}: {db:.1} dB against render {extra:?}");
        // minIP of the molecule is the background's colour (every ray meets a 0,
        // transparent here), so only the others must show something.
        if *name != "minip.png" {
            assert!(
                shot.pixels().any(|px| px.0[..3].iter().any(|&c| c > 40)),
                "{name} is black"
            );
        }
        shots.push(shot);
    }
    // The modes really differ, so matching each reference is not trivial.
    for (i, j) in [(0, 1), (1, 2), (0, 2)] {
        let db = psnr(&shots[i], &shots[j]).unwrap();
        assert!(db < 30.0, "{} vs {}: {db:.1} dB", cases[i].0, cases[j].0);
    }
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let commands: Vec<&str> = rep["edits"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["command"].as_str().unwrap())
        .collect();
    assert!(commands.contains(&"blend mip"), "{rep}");
    assert_eq!(rep["validation_messages"].as_array().unwrap().len(), 0);
}

#[test]
fn the_shade_checkbox_equals_render_shade() {
    let d = dir("shade");
    let p = |n: &str| d.join(n).to_str().unwrap().to_string();
    let script = format!(
        "size 320 240\ncamera 30 20 1.6\nslices 300\nwait 2\nscreenshot {a}\n\
         shade on\nwait 1\nscreenshot {b}\nquit\n",
        a = p("flat.png"),
        b = p("lit.png")
    );
    std::fs::write(d.join("s.txt"), &script).unwrap();
    let mut args: Vec<&str> = SOURCE.to_vec();
    let s = p("s.txt");
    args.extend(["--validation", "--script", &s]);
    let o = view_under_xvfb(&args);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "view failed:\n{stderr}");
    assert!(
        !stderr.contains("vulkan: ["),
        "validation output:\n{stderr}"
    );
    let (flat, lit) = (
        image::open(d.join("flat.png")).unwrap().to_rgba8(),
        image::open(d.join("lit.png")).unwrap().to_rgba8(),
    );
    let want_lit = render(&d.join("ref-lit.png"), "320x240", "30,20,1.6", &["--shade"]);
    let want_flat = render(&d.join("ref-flat.png"), "320x240", "30,20,1.6", &[]);
    let (l, f) = (
        psnr(&lit, &want_lit).unwrap(),
        psnr(&flat, &want_flat).unwrap(),
    );
    eprintln!("viewer vs render: shaded {l:.1} dB, unshaded {f:.1} dB");
    assert!(
        l >= 40.0 && f >= 40.0,
        "shaded {l:.1} dB, unshaded {f:.1} dB"
    );
    // The checkbox changed the picture (so the equality above is not trivial).
    assert!(psnr(&lit, &flat).unwrap() < 35.0);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn without_a_display_it_says_so_and_fails() {
    let o = Command::new(bin())
        .args(["view"])
        .args(SOURCE)
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .unwrap();
    assert!(!o.status.success());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("no display"), "{stderr}");
    assert!(stderr.contains("xvfb-run"), "{stderr}");
}

#[test]
fn a_bad_script_line_is_named_before_any_window() {
    let d = dir("bad");
    let s = d.join("bad.txt");
    std::fs::write(&s, "wait 1\nzoom -2\n").unwrap();
    let o = Command::new(bin())
        .args(["view"])
        .args(SOURCE)
        .args(["--script", s.to_str().unwrap()])
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .unwrap();
    assert!(!o.status.success());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("bad.txt:2"), "{stderr}");
    assert!(stderr.contains("positive"), "{stderr}");
}

#[test]
fn unknown_present_mode_is_refused() {
    let o = Command::new(bin())
        .args(["view"])
        .args(SOURCE)
        .args(["--present-mode", "vsync"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("fifo, mailbox or immediate"));
}
