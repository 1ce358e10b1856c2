//! `--channel` end to end: a two-channel NRRD ray cast with one colormap per channel,
//! `convert` keeping every channel, and the errors on bad specs, on indices the file
//! does not have, on `--tf` with several channels, on MIP, and on 5 channels.

mod common;

use common::sparsevol;

use std::path::{Path, PathBuf};
use std::process::Output;

fn dir(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "sparsevol-cli-channels-{}-{test}",
        std::process::id()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A 2-channel u8 NRRD (vector axis first): channel 0 bright in the left half,
/// channel 1 in the right half.
fn two_channel(path: &Path) {
    let d = [16usize, 12, 10];
    let mut data = Vec::new();
    for k in 0..d[2] {
        for j in 0..d[1] {
            for i in 0..d[0] {
                let inner = (2..10).contains(&j) && (2..8).contains(&k);
                data.push(if inner && (2..7).contains(&i) { 200 } else { 0 });
                data.push(if inner && (9..14).contains(&i) {
                    230
                } else {
                    0
                });
            }
        }
    }
    let head = format!(
        "NRRD0004\ntype: uint8\ndimension: 4\nsizes: 2 {} {} {}\n\
         kinds: vector domain domain domain\nencoding: raw\n\n",
        d[0], d[1], d[2]
    );
    std::fs::write(path, [head.as_bytes(), &data].concat()).unwrap();
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn raycast_draws_each_channel_with_its_colormap() {
    let d = dir("raycast");
    let input = d.join("two.nrrd");
    two_channel(&input);
    let png = d.join("two.png");
    let base = [
        "raycast",
        "--input",
        input.to_str().unwrap(),
        "--size",
        "48x32",
        "--camera",
        "0,0,1.6",
        "--mode",
        "standard",
        "--json",
    ];
    let run = |extra: &[&str]| {
        let mut a: Vec<&str> = base.to_vec();
        a.extend(extra);
        sparsevol(&a)
    };
    let o = run(&[
        "--channel",
        "0:red:50:200:0.8",
        "--channel",
        "1:blue:50:230:0.8",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["channels"], 2, "{v}");
    let img = image::open(&png).unwrap().to_rgb8();
    // Channel 0 (red) lights one half of the image, channel 1 (blue) the other
    // (which half depends on the camera's handedness, not tested here).
    let (mut left, mut right) = ([0u64; 3], [0u64; 3]);
    for (x, _, p) in img.enumerate_pixels() {
        let side = if x < img.width() / 2 {
            &mut left
        } else {
            &mut right
        };
        for c in 0..3 {
            side[c] += p[c] as u64;
        }
    }
    if left[0] < left[2] {
        std::mem::swap(&mut left, &mut right);
    }
    assert!(left[0] > 4 * left[2] && left[0] > 1000, "{left:?}");
    assert!(right[2] > 4 * right[0] && right[2] > 1000, "{right:?}");
    assert_eq!(left[1] + right[1], 0, "no green in red + blue");
    // The same with --skip (bricks from the union of both channels' relevance).
    let o = run(&[
        "--channel",
        "0:red:50:200:0.8",
        "--channel",
        "1:blue:50:230:0.8",
        "--skip",
        "--against",
        png.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let psnr = v["against"]["psnr_db"].as_f64().unwrap();
    assert!(psnr >= 40.0, "skip vs no skip: {psnr} dB");
    // Defaults without --channel: magenta and green.
    let o = run(&[]);
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn bad_channel_use_is_refused_clearly() {
    let d = dir("bad");
    let input = d.join("two-bad.nrrd");
    two_channel(&input);
    let i = input.to_str().unwrap();
    let cases: &[(&[&str], i32, &str)] = &[
        (
            &["--channel", "0:red:50:200"],
            2,
            "4 fields given, 5 needed",
        ),
        (
            &["--channel", "0:mauve:0:1:1"],
            2,
            "`mauve` is not a channel colour",
        ),
        (&["--channel", "0:red:9:3:1"], 2, "HI 3 is not above LO 9"),
        (
            &["--channel", "2:red:0:255:1"],
            1,
            "--channel 2: the source has 2 channels (0..=1)",
        ),
        (
            &["--channel", "1:red:0:255:1", "--channel", "1:blue:0:255:1"],
            1,
            "--channel 1 is given twice",
        ),
        (&["--tf", "viridis"], 1, "the source has 2 channels"),
        (&["--blend", "mip"], 1, "composite only"),
    ];
    for (extra, code, says) in cases {
        let mut a = vec!["raycast", "--input", i, "--size", "8x8"];
        a.extend(*extra);
        let o = sparsevol(&a);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(*code), "{extra:?}: {e}");
        assert!(e.contains(says), "{extra:?}: {e}");
    }
    // Five channels.
    let five = d.join("five.mha");
    let mut bytes = b"ObjectType = Image\nNDims = 3\nDimSize = 2 2 2\nElementNumberOfChannels = 5\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n".to_vec();
    bytes.extend([0u8; 40]);
    std::fs::write(&five, bytes).unwrap();
    let o = sparsevol(&[
        "raycast",
        "--input",
        five.to_str().unwrap(),
        "--size",
        "8x8",
    ]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("ElementNumberOfChannels: 5 channels; at most 4"),
        "{e}"
    );
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn convert_keeps_every_channel() {
    let d = dir("convert");
    let input = d.join("two-conv.nrrd");
    two_channel(&input);
    let original = sparsevol::core::io::read_channels(&input).unwrap().0;
    for out in ["c.mha", "c.nrrd"] {
        let out = d.join(out);
        let o = sparsevol(&[
            "convert",
            "--input",
            input.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(stderr(&o).contains("x 2 channels"), "{}", stderr(&o));
        let back = sparsevol::core::io::read_channels(&out).unwrap().0;
        assert_eq!(back.len(), 2);
        for (a, b) in original.volumes().iter().zip(back.volumes()) {
            match (a.data(), b.data()) {
                (sparsevol::core::VoxelData::U8(x), sparsevol::core::VoxelData::U8(y)) => {
                    assert_eq!(x, y)
                }
                _ => panic!("type changed"),
            }
        }
    }
    std::fs::remove_dir_all(&d).ok();
}

/// `render --channel` on lavapipe (validation on) against `raycast --skip` of the same
/// stack and view: ≥ 40 dB (the GPU tests' threshold).
#[test]
fn render_draws_a_stack_like_the_ray_caster() {
    let d = dir("render");
    let input = d.join("two-gpu.nrrd");
    two_channel(&input);
    let gpu = d.join("gpu.png");
    let i = input.to_str().unwrap();
    let ch = [
        "--channel",
        "0:red:50:200:0.8",
        "--channel",
        "1:blue:50:230:0.8",
    ];
    let mut a = vec![
        "render",
        "--input",
        i,
        "--size",
        "48x32",
        "--camera",
        "20,15,1.6",
        "--validation",
        "--json",
        "--out",
        gpu.to_str().unwrap(),
    ];
    a.extend(ch);
    let o = sparsevol(&a);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["channels"], 2, "{v}");
    let mut a = vec![
        "raycast",
        "--input",
        i,
        "--size",
        "48x32",
        "--camera",
        "20,15,1.6",
        "--mode",
        "standard",
        "--step",
        "0.1",
        "--early-termination",
        "0",
        "--skip",
        "--json",
        "--against",
        gpu.to_str().unwrap(),
    ];
    a.extend(ch);
    let o = sparsevol(&a);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let psnr = v["against"]["psnr_db"].as_f64().unwrap();
    eprintln!("render vs raycast, 2 channels: {psnr:.1} dB");
    assert!(psnr >= 40.0, "{psnr} dB");
    std::fs::remove_dir_all(&d).ok();
}
