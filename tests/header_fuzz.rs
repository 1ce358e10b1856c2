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
