//! Real files nobody here wrote, from Debian packages and PyPI. Expected values were
//! computed independently (Python's gzip/struct/zlib, and tifffile for the TIFF), not
//! with our readers. A missing file FAILS the test with the command that installs it;
//! nothing is skipped. Setup: `scripts/fetch-test-data.sh` (apt-get install
//! mricron-data insighttoolkit5-examples; stardist's img3d.tif into tests/data/).

mod common;

use std::path::PathBuf;

use sparsevol::core::io::{self, colormap};
use sparsevol::core::{Volume, VoxelData, VoxelType};

const MRICRON: &str = "/usr/share/mricron";
const ITK: &str = "/usr/share/doc/insighttoolkit5-examples/examples/Data";

fn need(path: &str, how: &str) -> PathBuf {
    let p = PathBuf::from(path);
    assert!(p.is_file(), "{path} is missing: {how}");
    p
}

fn mricron(rel: &str) -> PathBuf {
    need(
        &format!("{MRICRON}/{rel}"),
        "install mricron-data: apt-get install mricron-data",
    )
}

fn itk(rel: &str) -> PathBuf {
    need(
        &format!("{ITK}/{rel}"),
        "install insighttoolkit5-examples: apt-get install insighttoolkit5-examples",
    )
}

fn stardist(rel: &str) -> PathBuf {
    let root = env!("CARGO_MANIFEST_DIR");
    need(
        &format!("{root}/tests/data/stardist/{rel}"),
        "fetch it from PyPI: scripts/fetch-test-data.sh",
    )
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = flate2::Crc::new();
    c.update(bytes);
    c.sum()
}

fn le_bytes(v: &Volume) -> Vec<u8> {
    match v.data() {
        VoxelData::U8(d) => d.clone(),
        VoxelData::U16(d) => d.iter().flat_map(|x| x.to_le_bytes()).collect(),
        VoxelData::F32(d) => d.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}

fn sum(v: &Volume) -> f64 {
    common::values(v).iter().map(|&x| x as f64).sum()
}

#[test]
fn mricron_ch2_nii_gz() {
    let (v, notes) = io::read_volume(&mricron("templates/ch2.nii.gz")).unwrap();
    assert_eq!(v.dims(), [181, 217, 181]);
    assert_eq!(v.spacing(), [1.0, 1.0, 1.0]);
    assert_eq!(v.voxel_type(), VoxelType::U8);
    assert!(notes.is_empty(), "{notes:?}");
    assert_eq!(sum(&v), 317151210.0);
    assert_eq!(crc32(&le_bytes(&v)), 3280085847);
    assert_eq!(v.value(90, 108, 90), 33.0);
    assert_eq!(v.value(100, 100, 100), 109.0);
    assert_eq!(v.range(), (0.0, 254.0));
}

#[test]
fn mricron_luts_binary_and_text() {
    let nih =
        colormap::parse_lut(&std::fs::read(mricron("lut/NIH.lut")).unwrap(), "NIH.lut").unwrap();
    let hot =
        colormap::parse_lut(&std::fs::read(mricron("lut/1hot.lut")).unwrap(), "1hot.lut").unwrap();
    let b = |c: [f32; 3]| c.map(|x| (x * 255.0).round() as u8);
    assert_eq!(nih.len(), 256);
    assert_eq!(
        [b(nih[0]), b(nih[128]), b(nih[255])],
        [[0, 0, 0], [5, 255, 5], [0, 0, 0]]
    );
    assert_eq!(
        [b(hot[0]), b(hot[128]), b(hot[255])],
        [[3, 0, 0], [255, 88, 0], [255, 255, 255]]
    );
    // blue_otto.lut is a text LUT: "S <index> <r> <g> <b>" rows after a header.
    let otto = colormap::parse_lut(
        &std::fs::read(mricron("lut/blue_otto.lut")).unwrap(),
        "blue_otto.lut",
    )
    .unwrap();
    assert_eq!(otto.len(), 256);
    assert_eq!(b(otto[0]), [0, 0, 0]);
    assert_eq!(b(otto[1]), [0, 0, 128]);
    // A LUT file through --tf with an opacity ramp, over ch2's range.
    let spec = mricron("lut/1hot.lut").to_string_lossy().to_string();
    let ramp = colormap::OpacityRamp::parse("40:254:0.8").unwrap();
    let (tf, _) = colormap::load_colormap(&spec, (0.0, 254.0), 256, Some(ramp)).unwrap();
    assert_eq!(tf.domain(), (0.0, 254.0));
    assert_eq!(tf.table()[0][3], 0.0);
    assert_eq!(tf.table()[255], [1.0, 1.0, 1.0, 0.8]);
}

#[test]
fn itk_nifti_int16_to_u16() {
    let (v, notes) = io::read_volume(&itk("KmeansTest_T1UCharRaw.nii.gz")).unwrap();
    assert_eq!(v.dims(), [128, 128, 62]);
    assert_eq!(v.spacing(), [2.0, 2.0, 3.0]);
    assert_eq!(v.voxel_type(), VoxelType::U16, "i16 file, all >= 0");
    assert!(notes.iter().any(|n| n.contains("i16")), "{notes:?}");
    assert_eq!(sum(&v), 19533798.0);
    assert_eq!(v.range(), (0.0, 255.0));
    assert_eq!(v.value(64, 64, 31), 97.0);
}

#[test]
fn mricron_inia19_float32() {
    let (v, _) = io::read_volume(&mricron("templates/inia19-t1-brain.nii.gz")).unwrap();
    assert_eq!(v.dims(), [168, 206, 128]);
    assert_eq!(v.spacing(), [0.5, 0.5, 0.5]);
    assert_eq!(v.voxel_type(), VoxelType::F32);
    assert!((sum(&v) - 75356682.643).abs() < 1e-2, "{}", sum(&v));
    assert_eq!(v.range().1, 383.17554_f32);
    assert_eq!(v.value(84, 103, 64), 88.77369_f32);
}

#[test]
fn itk_metaimage_mha_with_detached_raw() {
    let (v, _) = io::read_volume(&itk("BrainProtonDensity3Slices.mha")).unwrap();
    assert_eq!(v.dims(), [181, 217, 3]);
    assert_eq!(v.spacing(), [1.0, 1.0, 1.0]);
    assert_eq!(v.voxel_type(), VoxelType::U8);
    assert_eq!(sum(&v), 14725708.0);
    assert_eq!(crc32(&le_bytes(&v)), 2756184881);
    assert_eq!(v.value(90, 108, 1), 228.0);
}

#[test]
fn itk_2d_and_multichannel_files_are_refused_clearly() {
    let e = io::read_volume(&itk("CorpusCallosumMeanShape.mha"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("DimSize: 2-D image (sizes [58, 31])") && e.contains("expected a 3-D volume"),
        "{e}"
    );
    let e = io::read_volume(&itk("BrainProtonDensitySliceBorder20.nhdr"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("sizes: 2-D image (sizes [221, 257])"), "{e}");
    let e = io::read_volume(&itk("BayesianClassifierInitializerMemberships.mhd"))
        .unwrap_err()
        .to_string();
    // Four channels are read now (issue 13 item 4); this file is 2-D.
    assert!(e.contains("DimSize: 2-D image (sizes [181, 217])"), "{e}");
}

#[test]
fn stardist_img3d_tif() {
    let (v, _) = io::read_volume(&stardist("img3d.tif")).unwrap();
    assert_eq!(v.dims(), [57, 61, 31]);
    assert_eq!(v.voxel_type(), VoxelType::U16);
    assert_eq!(
        v.spacing(),
        [1.0, 1.0, 1.0],
        "XResolution 1/1, no ImageJ spacing"
    );
    assert_eq!(sum(&v), 21342435.0);
    assert_eq!(crc32(&le_bytes(&v)), 1954158892);
    assert_eq!(v.range(), (104.0, 375.0));
    assert_eq!(v.value(28, 30, 15), 181.0);
    assert_eq!(v.value(0, 0, 0), 145.0);
    assert_eq!(v.value(56, 60, 30), 219.0);
}
