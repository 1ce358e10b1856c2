//! Helpers shared by the I/O, channel and CLI tests: scratch files, generated volumes,
//! running the binary.
#![allow(dead_code)]

use std::path::PathBuf;

use sparsevol::core::channels::Channels;
use sparsevol::core::{Volume, VoxelData};

/// Runs the `sparsevol` binary with `args`, output captured.
pub fn sparsevol(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_sparsevol"))
        .args(args)
        .output()
        .expect("run sparsevol")
}

/// A fresh scratch directory for one test.
pub fn scratch(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sparsevol-io-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Deterministic pseudo-random numbers (xorshift).
pub struct Rng(pub u64);
impl Rng {
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
}

/// A generated volume of odd dims and non-trivial spacing in each storage type:
/// a sparse blob (most samples 0) plus noise, so gzip has something to do.
pub fn generated(kind: &str) -> Volume {
    let dims = [37, 23, 11];
    let spacing = [0.3, 1.7, 2.25];
    let n = dims.iter().product::<usize>();
    let mut rng = Rng(0x9e3779b97f4a7c15);
    let blob = |i: usize| {
        let (x, y, z) = (
            i % dims[0],
            (i / dims[0]) % dims[1],
            i / (dims[0] * dims[1]),
        );
        let d = (x as f32 - 18.0).powi(2) + (y as f32 - 11.0).powi(2) + (z as f32 - 5.0).powi(2);
        d < 40.0
    };
    let data = match kind {
        "u8" => VoxelData::U8(
            (0..n)
                .map(|i| if blob(i) { (rng.next() % 256) as u8 } else { 0 })
                .collect(),
        ),
        "u16" => VoxelData::U16(
            (0..n)
                .map(|i| {
                    if blob(i) {
                        (rng.next() % 65536) as u16
                    } else {
                        0
                    }
                })
                .collect(),
        ),
        _ => VoxelData::F32(
            (0..n)
                .map(|i| {
                    if blob(i) {
                        (rng.next() % 1_000_000) as f32 * 1.0e-3 - 250.0
                    } else {
                        0.0
                    }
                })
                .collect(),
        ),
    };
    Volume::new(dims, spacing, data).unwrap()
}

/// Asserts two volumes are identical: dims, spacing, type, every sample bit.
pub fn assert_same(a: &Volume, b: &Volume) {
    assert_eq!(a.dims(), b.dims());
    assert_eq!(a.spacing().map(f32::to_bits), b.spacing().map(f32::to_bits));
    match (a.data(), b.data()) {
        (VoxelData::U8(x), VoxelData::U8(y)) => assert!(x == y, "u8 samples differ"),
        (VoxelData::U16(x), VoxelData::U16(y)) => assert!(x == y, "u16 samples differ"),
        (VoxelData::F32(x), VoxelData::F32(y)) => assert!(
            x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits()),
            "f32 samples differ"
        ),
        (x, y) => panic!("types differ: {} vs {}", x.voxel_type(), y.voxel_type()),
    }
}

/// The samples as f32.
pub fn values(v: &Volume) -> Vec<f32> {
    match v.data() {
        VoxelData::U8(x) => x.iter().map(|&s| s as f32).collect(),
        VoxelData::U16(x) => x.iter().map(|&s| s as f32).collect(),
        VoxelData::F32(x) => x.clone(),
    }
}

/// The two-channel test volume of the GPU comparison: channel 0 a ball on the left,
/// channel 1 a box on the right, so that from the front they occupy different pixels.
pub fn two_regions() -> Channels {
    let d = [40usize, 24, 24];
    let n = d[0] * d[1] * d[2];
    let (mut a, mut b) = (vec![0u8; n], vec![0u8; n]);
    for k in 0..d[2] {
        for j in 0..d[1] {
            for i in 0..d[0] {
                let idx = i + d[0] * (j + d[1] * k);
                let (x, y, z) = (i as f32 - 10.0, j as f32 - 12.0, k as f32 - 12.0);
                let r = (x * x + y * y + z * z).sqrt();
                a[idx] = (255.0 * (1.0 - r / 8.0).clamp(0.0, 1.0)) as u8;
                if (24..36).contains(&i) && (6..18).contains(&j) && (6..18).contains(&k) {
                    b[idx] = 180 + (i as u8 % 4) * 20;
                }
            }
        }
    }
    Channels::new(vec![
        Volume::new(d, [1.0; 3], VoxelData::U8(a)).unwrap(),
        Volume::new(d, [1.0; 3], VoxelData::U8(b)).unwrap(),
    ])
    .unwrap()
}
