//! Randomized header tests run in the normal suite (the `fuzz/` cargo-fuzz targets
//! need nightly; these need nothing): the NRRD and MetaImage header parsers and whole
//! files through `read_volume` must return a value or an error for any input, never
//! panic, and when they succeed the volume must match the header.

mod common;

use std::path::Path;

use proptest::prelude::*;
use sparsevol::core::io::{self, metaimage, nrrd};

fn nrrd_line() -> impl Strategy<Value = String> {
    let num = prop_oneof![
        Just("0".to_string()),
        Just("-1".to_string()),
        Just("1".to_string()),
        Just("2".to_string()),
        Just("3".to_string()),
        Just("18446744073709551616".to_string()),
        Just("nan".to_string()),
        Just("1e308".to_string()),
        (0u32..70000).prop_map(|n| n.to_string()),
        "[ -~]{0,6}",
    ];
    let nums = prop::collection::vec(num, 0..6).prop_map(|v| v.join(" "));
    let ty = prop_oneof![
        Just("uint8"),
        Just("short"),
        Just("float"),
        Just("double"),
        Just("uint"),
        Just("long long"),
        Just("block"),
        Just(""),
    ];
    prop_oneof![
        ty.prop_map(|t| format!("type: {t}")),
        nums.clone().prop_map(|n| format!("dimension: {n}")),
        nums.clone().prop_map(|n| format!("sizes: {n}")),
        nums.clone().prop_map(|n| format!("spacings: {n}")),
        nums.clone().prop_map(|n| format!("byte skip: {n}")),
        nums.clone().prop_map(|n| format!("line skip: {n}")),
        "(\\([-0-9.,e]{0,12}\\) ?){0,4}|none".prop_map(|d| format!("space directions: {d}")),
        prop_oneof![
            Just("raw"),
            Just("gzip"),
            Just("gz"),
            Just("ascii"),
            Just("")
        ]
        .prop_map(|e| format!("encoding: {e}")),
        prop_oneof![Just("little"), Just("big"), Just("middle")]
            .prop_map(|e| format!("endian: {e}")),
        "[ -~]{0,30}",
        Just("# comment".to_string()),
        Just("key:=value".to_string()),
    ]
}

fn meta_line() -> impl Strategy<Value = String> {
    let nums = prop::collection::vec(
        prop_oneof![
            (0u32..5000).prop_map(|n| n.to_string()),
            "[ -~]{0,5}",
            Just("-1".to_string())
        ],
        0..5,
    )
    .prop_map(|v| v.join(" "));
    prop_oneof![
        nums.clone().prop_map(|n| format!("NDims = {n}")),
        nums.clone().prop_map(|n| format!("DimSize = {n}")),
        nums.clone().prop_map(|n| format!("ElementSpacing = {n}")),
        nums.clone().prop_map(|n| format!("HeaderSize = {n}")),
        nums.clone()
            .prop_map(|n| format!("ElementNumberOfChannels = {n}")),
        prop_oneof![
            Just("MET_UCHAR"),
            Just("MET_SHORT"),
            Just("MET_DOUBLE"),
            Just("MET_STRING"),
            Just("")
        ]
        .prop_map(|t| format!("ElementType = {t}")),
        prop_oneof![Just("True"), Just("False"), Just("maybe")]
            .prop_map(|b| format!("CompressedData = {b}")),
        prop_oneof![Just("True"), Just("False")].prop_map(|b| format!("ElementByteOrderMSB = {b}")),
        "[ -~]{0,30}",
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, .. ProptestConfig::default() })]

    #[test]
    fn nrrd_parser_never_panics(lines in prop::collection::vec(nrrd_line(), 0..14), magic in prop_oneof![Just("NRRD0004"), Just("NRRD0001"), Just("NRRD"), Just("")]) {
        let text = format!("{magic}\n{}\n", lines.join("\n"));
        let _ = nrrd::parse_header(Path::new("p.nrrd"), &text);
    }

    #[test]
    fn metaimage_parser_never_panics(mut lines in prop::collection::vec(meta_line(), 0..12), local in any::<bool>()) {
        if local {
            lines.push("ElementDataFile = LOCAL".into());
        }
        let _ = metaimage::parse_header(Path::new("p.mha"), &lines.join("\n"));
    }

    #[test]
    fn any_text_never_panics(text in "\\PC{0,400}") {
        let _ = nrrd::parse_header(Path::new("p.nrrd"), &text);
        let _ = metaimage::parse_header(Path::new("p.mha"), &text);
    }
}

/// Mutated real files (bytes flipped, cut, inserted) through `read_volume`.
fn mutations(seed: &[u8], ext: &str, cases: u32) {
    let dir = common::scratch(&format!("fuzz-{ext}"));
    let path = dir.join(format!("m.{ext}"));
    let mut rng = common::Rng(0x2545f4914f6cdd1d ^ seed.len() as u64);
    for _ in 0..cases {
        let mut b = seed.to_vec();
        for _ in 0..1 + rng.next() % 4 {
            let at = (rng.next() as usize) % b.len().max(1);
            match rng.next() % 4 {
                0 if !b.is_empty() => b[at] = rng.next() as u8,
                1 => b.truncate(at),
                2 => b.insert(
                    at.min(b.len()),
                    b"0123456789 \n:=-"[(rng.next() % 15) as usize],
                ),
                _ if !b.is_empty() => b[at] ^= 1 << (rng.next() % 8),
                _ => {}
            }
        }
        std::fs::write(&path, &b).unwrap();
        let r = std::panic::catch_unwind(|| io::read_volume(&path));
        match r {
            Err(_) => panic!(
                "panic on input {:?}",
                String::from_utf8_lossy(&b[..b.len().min(300)])
            ),
            Ok(Ok((v, _))) => {
                let [x, y, z] = v.dims();
                assert!(x >= 2 && y >= 2 && z >= 2);
            }
            Ok(Err(_)) => {}
        }
    }
}

#[test]
fn mutated_files_never_panic() {
    let dir = common::scratch("fuzz-seeds");
    for (kind, gzip) in [("u8", false), ("u16", true), ("f32", false)] {
        let v = common::generated(kind);
        let p = dir.join(format!("s-{kind}.nrrd"));
        nrrd::write(&p, &v, gzip).unwrap();
        mutations(&std::fs::read(&p).unwrap(), "nrrd", 700);
        let m = dir.join(format!("s-{kind}.mha"));
        metaimage::write(&m, &v, gzip).unwrap();
        mutations(&std::fs::read(&m).unwrap(), "mha", 700);
    }
}

// ---- Issue 12: colormap readers, NIfTI and TIFF headers, the small flag parsers ----

use sparsevol::core::io::{colormap as cmap, nifti};
use sparsevol::core::{ControlPoint, TransferFunction};

/// Numbers as a hostile colormap or header writes them.
fn hostile_float() -> impl Strategy<Value = f32> {
    prop_oneof![
        any::<f32>(),
        Just(f32::MAX),
        Just(-f32::MAX),
        Just(f32::MIN_POSITIVE),
        Just(1e-45),
        Just(16_777_216.0),
        Just(0.0),
        -1e3f32..1e3,
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..Default::default() })]

    /// Any control points: a table or an error, and every lookup and range-max of a
    /// table is finite (the panic of issue 12 was a span beyond f32).
    #[test]
    fn colormap_from_any_points_is_finite(
        values in prop::collection::vec(hostile_float(), 1..6),
        alpha in prop::collection::vec(0.0f32..=1.0, 6),
        entries in 2usize..300,
        probes in prop::collection::vec(hostile_float(), 4),
    ) {
        let points: Vec<ControlPoint> = values
            .iter()
            .zip(&alpha)
            .map(|(&value, &a)| ControlPoint { value, rgba: [a, 1.0 - a, 0.5, a] })
            .collect();
        if let Ok(tf) = TransferFunction::from_points(&points, entries) {
            let (lo, hi) = tf.domain();
            prop_assert!(lo.is_finite() && hi.is_finite() && hi > lo);
            for &v in probes.iter().chain(&[f32::NAN, lo, hi]) {
                prop_assert!(tf.lookup(v).iter().all(|c| c.is_finite()));
                for &w in &probes {
                    prop_assert!(tf.max_alpha(v, w).is_finite());
                }
            }
        }
    }

    /// CSV, ParaView JSON and LUT readers on any text or bytes.
    #[test]
    fn colormap_readers_never_panic(
        text in "\\PC{0,300}",
        lines in prop::collection::vec(
            (hostile_float(), hostile_float(), 0.0f32..=1.0)
                .prop_map(|(v, c, a)| format!("{v:e},{c},{a},{a},{a}")),
            0..6,
        ),
        bytes in prop::collection::vec(any::<u8>(), 0..900),
    ) {
        let csv = lines.join("\n");
        for t in [&text, &csv] {
            if let Ok(points) = TransferFunction::parse_csv(t, "f.csv") {
                let _ = TransferFunction::from_points(&points, 64);
            }
        }
        let json = format!(
            "[{{\"Name\":\"x\",\"RGBPoints\":[{}]}}]",
            lines.join(",").replace(',', ", ")
        );
        let _ = cmap::parse_paraview_json(&json, "f.json");
        let _ = cmap::parse_paraview_json(&text, "f.json");
        let _ = cmap::parse_lut(&bytes, "f.lut");
        let _ = cmap::parse_lut(text.as_bytes(), "f.lut");
        let _ = cmap::OpacityRamp::parse(&text);
        let _ = sparsevol::core::Orbit::parse(&text);
        let _ = sparsevol::core::io::raw::parse_triple::<f32>(&text, "--spacing");
        let _ = sparsevol::core::io::raw::parse_triple::<usize>(&text, "--dims");
    }

    /// NIfTI-1 and NIfTI-2 headers with random fields: a header or an error.
    #[test]
    fn nifti_header_never_panics(
        mut head in prop::collection::vec(any::<u8>(), 348..=540),
        v2 in any::<bool>(),
        dims in prop::collection::vec(any::<i16>(), 8),
        datatype in prop::sample::select(vec![0i16, 2, 4, 8, 16, 32, 64, 128, 256, 512, 768, 1024, -1]),
        vox in hostile_float(),
        slope in hostile_float(),
    ) {
        if v2 {
            head.resize(540, 0);
            head[0..4].copy_from_slice(&540i32.to_le_bytes());
            head[4..8].copy_from_slice(b"n+2\0");
        } else {
            head.truncate(348);
            head[0..4].copy_from_slice(&348i32.to_le_bytes());
            for (i, d) in dims.iter().enumerate() {
                head[40 + 2 * i..42 + 2 * i].copy_from_slice(&d.to_le_bytes());
            }
            head[70..72].copy_from_slice(&datatype.to_le_bytes());
            head[108..112].copy_from_slice(&vox.to_le_bytes());
            head[112..116].copy_from_slice(&slope.to_le_bytes());
            head[344..348].copy_from_slice(b"n+1\0");
        }
        let _ = nifti::parse_header(Path::new("f.nii"), &head);
    }
}

/// A small NIfTI-1 file (4x4x4 u8) for mutation.
fn nifti_seed() -> Vec<u8> {
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    for (i, d) in [3i16, 4, 4, 4, 1, 1, 1, 1].iter().enumerate() {
        h[40 + 2 * i..42 + 2 * i].copy_from_slice(&d.to_le_bytes());
    }
    h[70..72].copy_from_slice(&2i16.to_le_bytes());
    h[72..74].copy_from_slice(&8i16.to_le_bytes());
    for i in 0..4 {
        h[76 + 4 * i..80 + 4 * i].copy_from_slice(&1f32.to_le_bytes());
    }
    h[108..112].copy_from_slice(&352f32.to_le_bytes());
    h[112..116].copy_from_slice(&1f32.to_le_bytes());
    h[344..348].copy_from_slice(b"n+1\0");
    h.extend((0..64u8).map(|x| x * 3));
    h
}

#[test]
fn mutated_nifti_and_tiff_never_panic() {
    mutations(&nifti_seed(), "nii", 700);
    let tif = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/hostile/imagej-5000000-slices.tif");
    mutations(&std::fs::read(tif).unwrap(), "tif", 700);
}
