//! `--view` and `--view-up` end to end on a small RAS volume (an NRRD with
//! `space: right-anterior-superior`): a blue slab fills the posterior half, a red slab
//! the anterior-superior quarter except its far left. From the anterior the red slab
//! hides the blue one in the image's upper half (superior is up) and the blue one shows
//! below it, and the subject's left (where red is missing) is on the image's right; from the
//! posterior the blue slab hides everything; from the superior (anterior up) red lies
//! in the upper half. The ray caster (`raycast`), the GPU (`render`) and the turntable
//! all go through the same camera. `--view` is refused for data in no named space.

mod common;

use common::sparsevol;

use std::path::{Path, PathBuf};

fn scratch() -> PathBuf {
    let d = std::env::temp_dir().join(format!("sparsevol-view-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

const N: usize = 24;

/// The test volume and its colormap; returns (volume path, colormap path). Blue is
/// faint per voxel (the 0 → 200 edge of the red slab passes through its values), the
/// slabs are thick enough to be nearly opaque.
fn write_inputs(dir: &Path) -> (PathBuf, PathBuf) {
    let mut data = vec![0u8; N * N * N];
    for k in 2..N - 2 {
        for j in 2..N - 2 {
            for i in 2..N - 2 {
                let v = if j < 10 {
                    100 // posterior slab, all heights
                } else if j >= 14 && k >= 12 && i >= 8 {
                    200 // anterior slab, superior half, most of the right (+x) side
                } else {
                    0
                };
                data[i + N * (j + N * k)] = v;
            }
        }
    }
    let mut bytes = format!(
        "NRRD0004\ntype: uint8\ndimension: 3\nsizes: {N} {N} {N}\n\
         space: right-anterior-superior\nspace directions: (1,0,0) (0,1,0) (0,0,1)\n\
         space origin: (0,0,0)\nkinds: domain domain domain\nencoding: raw\n\n"
    )
    .into_bytes();
    bytes.extend(data);
    let vol = dir.join("ras.nrrd");
    std::fs::write(&vol, bytes).unwrap();
    let tf = dir.join("two.csv");
    std::fs::write(
        &tf,
        "0,0,0,0,0\n60,0,0,1,0\n80,0,0,1,0.3\n120,0,0,1,0.3\n140,0,0,1,0\n\
         160,1,0,0,0\n180,1,0,0,0.5\n255,1,0,0,0.5\n",
    )
    .unwrap();
    (vol, tf)
}

/// Red minus blue at pixel `(x, y)`.
fn red_minus_blue(png: &Path, x: u32, y: u32) -> i32 {
    let img = image::open(png).unwrap().to_rgba8();
    let p = img.get_pixel(x, y);
    p[0] as i32 - p[2] as i32
}

/// Red minus blue at the centre column, a quarter from the top and from the bottom.
fn top_bottom(png: &Path) -> (i32, i32) {
    let (w, h) = image::image_dimensions(png).unwrap();
    (
        red_minus_blue(png, w / 2, h / 4 + 2),
        red_minus_blue(png, w / 2, 3 * h / 4 - 2),
    )
}

fn run_ok(args: &[&str]) {
    let o = sparsevol(args);
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn anatomical_views_put_the_expected_face_towards_the_camera() {
    let dir = scratch();
    let (vol, tf) = write_inputs(&dir);
    let (vol, tf) = (vol.to_str().unwrap(), tf.to_str().unwrap());
    for cmd in ["raycast", "render"] {
        let shot = |view: &str| {
            let png = dir.join(format!("{cmd}-{view}.png"));
            let mut args = vec![cmd, "--input", vol, "--tf", tf, "--size", "48x48"];
            args.extend(["--view", view, "--out", png.to_str().unwrap()]);
            if cmd == "render" {
                args.extend(["--slices", "200"]);
            }
            run_ok(&args);
            png
        };
        let png = shot("anterior");
        // 9 pixels either side of the centre near the top: world x ≈ 5 (the subject's
        // left, no red there) shows on the image's right, x ≈ 18 on its left.
        let (right, left) = (
            red_minus_blue(&png, 24 + 9, 14),
            red_minus_blue(&png, 24 - 9, 14),
        );
        assert!(
            right < -100,
            "{cmd} anterior: subject's left on the right, got {right}"
        );
        assert!(
            left > 100,
            "{cmd} anterior: subject's right on the left, got {left}"
        );
        let shot = |view: &str| top_bottom(&shot(view));
        let (top, bottom) = top_bottom(&png);
        assert!(top > 100, "{cmd} anterior: red on top expected, got {top}");
        assert!(
            bottom < -100,
            "{cmd} anterior: blue below expected, got {bottom}"
        );
        let (top, bottom) = shot("posterior");
        assert!(
            top < -100 && bottom < -100,
            "{cmd} posterior: {top} {bottom}"
        );
        let (top, bottom) = shot("superior");
        assert!(top > 100, "{cmd} superior: anterior (red) up, got {top}");
        assert!(
            bottom < -100,
            "{cmd} superior: posterior (blue) down, got {bottom}"
        );
    }
    // --view-up 0,0,1 with an explicit camera looking from +y (the anterior side) is
    // the anterior view; the default +y up sees the volume from another side.
    let png = dir.join("up.png");
    run_ok(&[
        "raycast",
        "--input",
        vol,
        "--tf",
        tf,
        "--size",
        "48x48",
        "--view-up",
        "0,0,1",
        "--camera",
        "180,0,1.6",
        "--out",
        png.to_str().unwrap(),
    ]);
    let (top, bottom) = top_bottom(&png);
    assert!(
        top > 100 && bottom < -100,
        "--view-up 0,0,1: {top} {bottom}"
    );
    // The turntable's first frame is the view asked for.
    let tt = dir.join("tt");
    run_ok(&[
        "render",
        "--input",
        vol,
        "--tf",
        tf,
        "--size",
        "48x48",
        "--view",
        "anterior",
        "--turntable",
        "2",
        "--slices",
        "200",
        "--out",
        tt.to_str().unwrap(),
    ]);
    let (top, bottom) = top_bottom(&tt.join("frame_0000.png"));
    assert!(
        top > 100 && bottom < -100,
        "turntable frame 0: {top} {bottom}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn view_is_refused_without_a_named_space() {
    let o = sparsevol(&[
        "raycast",
        "--dataset",
        "peak",
        "--scale",
        "0.125",
        "--size",
        "8x8",
        "--view",
        "anterior",
    ]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("no named anatomical space") && e.contains("--view-up"),
        "{e}"
    );
    let o = sparsevol(&["raycast", "--dataset", "peak", "--view", "front"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("anterior"));
    let o = sparsevol(&["raycast", "--dataset", "peak", "--view-up", "0,0,0"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("non-zero"));
}
