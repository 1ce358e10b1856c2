//! Volume formats: round trips through our writers (bit-exact, with spacing) and
//! hand-built files exercising each header feature (endian, detached data, byte
//! skip, space directions, 4-D, scaling, NIfTI-2, ImageJ TIFF spacing, raw.gz).

mod common;

use std::io::Write;
use std::path::Path;

use common::{assert_same, generated, scratch, values};
use sparsevol::core::io::{self, metaimage, nrrd, raw};
use sparsevol::core::{VoxelData, VoxelType};

#[test]
fn nrrd_round_trip_raw_and_gzip_bit_exact() {
    let dir = scratch("nrrd-rt");
    for kind in ["u8", "u16", "f32"] {
        let v = generated(kind);
        for gzip in [false, true] {
            let p = dir.join(format!("v-{kind}-{gzip}.nrrd"));
            nrrd::write(&p, &v, gzip).unwrap();
            let (back, notes) = io::read_volume(&p).unwrap();
            assert!(notes.is_empty(), "{notes:?}");
            assert_same(&v, &back);
        }
        let raw_len = std::fs::metadata(dir.join(format!("v-{kind}-false.nrrd")))
            .unwrap()
            .len();
        let gz_len = std::fs::metadata(dir.join(format!("v-{kind}-true.nrrd")))
            .unwrap()
            .len();
        assert!(
            gz_len < raw_len,
            "gzip did not compress: {gz_len} >= {raw_len}"
        );
    }
}

#[test]
fn metaimage_round_trip_raw_and_zlib_bit_exact() {
    let dir = scratch("mha-rt");
    for kind in ["u8", "u16", "f32"] {
        let v = generated(kind);
        for z in [false, true] {
            let p = dir.join(format!("v-{kind}-{z}.mha"));
            metaimage::write(&p, &v, z).unwrap();
            let (back, _) = io::read_volume(&p).unwrap();
            assert_same(&v, &back);
        }
    }
}

fn write_file(path: &Path, parts: &[&[u8]]) {
    let mut f = std::fs::File::create(path).unwrap();
    for p in parts {
        f.write_all(p).unwrap();
    }
}

fn gz(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

#[test]
fn nrrd_detached_big_endian_gzip_with_skip_and_directions() {
    let dir = scratch("nrrd-detached");
    // i16 big endian with one negative sample → stored as f32, values unchanged.
    let vals: Vec<i16> = (0..2 * 3 * 4).map(|i| i as i16 * 100 - 50).collect();
    let be: Vec<u8> = vals.iter().flat_map(|v| v.to_be_bytes()).collect();
    let mut skipped = b"JUNK".to_vec();
    skipped.extend(&be);
    std::fs::write(dir.join("d.raw.gz"), gz(&skipped)).unwrap();
    std::fs::write(
        dir.join("h.nhdr"),
        "NRRD0005\n# comment\ntype: short\ndimension: 3\nsizes: 2 3 4\n\
         space: left-posterior-superior\nspace directions: (0,0.5,0) (2,0,0) (0,0,-3)\n\
         endian: big\nencoding: gzip\nbyte skip: 4\ndata file: d.raw.gz\n",
    )
    .unwrap();
    let (v, notes) = io::read_volume(&dir.join("h.nhdr")).unwrap();
    assert_eq!(v.dims(), [2, 3, 4]);
    assert_eq!(v.spacing(), [0.5, 2.0, 3.0]);
    assert_eq!(v.voxel_type(), VoxelType::F32);
    assert_eq!(
        values(&v),
        vals.iter().map(|&x| x as f32).collect::<Vec<_>>()
    );
    assert!(
        notes.iter().any(|n| n.contains("i16") && n.contains("f32")),
        "{notes:?}"
    );
}

#[test]
fn nrrd_attached_u32_to_u16_and_4d_first_volume() {
    let dir = scratch("nrrd-4d");
    let n = 2 * 2 * 2;
    let vals: Vec<u32> = (0..2 * n as u32).map(|i| i * 1000).collect();
    let le: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
    let p = dir.join("t.nrrd");
    write_file(
        &p,
        &[
            b"NRRD0004\ntype: uint32\ndimension: 4\nsizes: 2 2 2 2\nspacings: 1 2 3 NaN\n\
              endian: little\nencoding: raw\n\n",
            &le,
        ],
    );
    let (v, notes) = io::read_volume(&p).unwrap();
    assert_eq!(v.dims(), [2, 2, 2]);
    assert_eq!(v.spacing(), [1.0, 2.0, 3.0]);
    assert_eq!(v.voxel_type(), VoxelType::U16);
    assert_eq!(
        values(&v),
        (0..8).map(|i| i as f32 * 1000.0).collect::<Vec<_>>()
    );
    assert!(
        notes.iter().any(|n| n.contains("first 3-D volume of 2")),
        "{notes:?}"
    );
}

#[test]
fn metaimage_detached_big_endian_f64_with_header_size() {
    let dir = scratch("mhd");
    let vals: Vec<f64> = (0..27).map(|i| i as f64 * 0.25 - 1.0).collect();
    let mut data = vec![0u8; 10];
    data.extend(vals.iter().flat_map(|v| v.to_be_bytes()));
    std::fs::write(dir.join("img.dat"), &data).unwrap();
    std::fs::write(
        dir.join("img.mhd"),
        "ObjectType = Image\nNDims = 3\nDimSize = 3 3 3\nElementSpacing = 0.5 0.5 1.5\n\
         BinaryData = True\nBinaryDataByteOrderMSB = True\nHeaderSize = 10\n\
         ElementType = MET_DOUBLE\nElementDataFile = img.dat\n",
    )
    .unwrap();
    let (v, notes) = io::read_volume(&dir.join("img.mhd")).unwrap();
    assert_eq!(v.dims(), [3, 3, 3]);
    assert_eq!(v.spacing(), [0.5, 0.5, 1.5]);
    assert_eq!(
        values(&v),
        vals.iter().map(|&x| x as f32).collect::<Vec<_>>()
    );
    assert!(notes.iter().any(|n| n.contains("f64")), "{notes:?}");
}

/// A NIfTI-1 file: 348-byte header, 4 bytes of extension flag, then data.
pub fn nifti1(
    dims: &[i16],
    datatype: i16,
    bitpix: i16,
    pixdim: [f32; 3],
    slope: f32,
    inter: f32,
    data: &[u8],
) -> Vec<u8> {
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    let mut dim = [0i16; 8];
    dim[0] = dims.len() as i16;
    dim[1..=dims.len()].copy_from_slice(dims);
    for (i, d) in dim.iter().enumerate() {
        h[40 + 2 * i..42 + 2 * i].copy_from_slice(&d.to_le_bytes());
    }
    h[70..72].copy_from_slice(&datatype.to_le_bytes());
    h[72..74].copy_from_slice(&bitpix.to_le_bytes());
    let pd = [1.0, pixdim[0], pixdim[1], pixdim[2], 1.0, 1.0, 1.0, 1.0f32];
    for (i, p) in pd.iter().enumerate() {
        h[76 + 4 * i..80 + 4 * i].copy_from_slice(&p.to_le_bytes());
    }
    h[108..112].copy_from_slice(&352f32.to_le_bytes());
    h[112..116].copy_from_slice(&slope.to_le_bytes());
    h[116..120].copy_from_slice(&inter.to_le_bytes());
    h[344..348].copy_from_slice(b"n+1\0");
    h.extend_from_slice(data);
    h
}

#[test]
fn nifti1_scaling_4d_and_gzip() {
    let dir = scratch("nii");
    let vals: Vec<i16> = (0..2 * 2 * 3 * 2).map(|i| i as i16 - 3).collect();
    let le: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
    let file = nifti1(&[2, 2, 3, 2], 4, 16, [0.9, -1.1, 2.0], 0.5, 10.0, &le);
    std::fs::write(dir.join("a.nii"), &file).unwrap();
    std::fs::write(dir.join("a.nii.gz"), gz(&file)).unwrap();
    for name in ["a.nii", "a.nii.gz"] {
        let (v, notes) = io::read_volume(&dir.join(name)).unwrap();
        assert_eq!(v.dims(), [2, 2, 3]);
        assert_eq!(v.spacing(), [0.9, 1.1, 2.0], "|pixdim| used");
        let want: Vec<f32> = vals[..12].iter().map(|&x| x as f32 * 0.5 + 10.0).collect();
        assert_eq!(values(&v), want);
        assert!(
            notes.iter().any(|n| n.contains("first 3-D volume of 2")),
            "{notes:?}"
        );
        assert!(
            notes.iter().any(|n| n.contains("scl_slope 0.5")),
            "{notes:?}"
        );
    }
}

#[test]
fn nifti2_header_by_hand() {
    let dir = scratch("nii2");
    let mut h = vec![0u8; 544];
    h[0..4].copy_from_slice(&540i32.to_le_bytes());
    h[4..12].copy_from_slice(b"n+2\0\r\n\x1a\n");
    h[12..14].copy_from_slice(&512i16.to_le_bytes()); // uint16
    h[14..16].copy_from_slice(&16i16.to_le_bytes());
    for (i, d) in [3i64, 3, 2, 2, 1, 1, 1, 1].iter().enumerate() {
        h[16 + 8 * i..24 + 8 * i].copy_from_slice(&d.to_le_bytes());
    }
    for (i, p) in [1.0f64, 0.25, 0.5, 4.0].iter().enumerate() {
        h[104 + 8 * i..112 + 8 * i].copy_from_slice(&p.to_le_bytes());
    }
    h[168..176].copy_from_slice(&544i64.to_le_bytes());
    h[176..184].copy_from_slice(&1.0f64.to_le_bytes());
    let vals: Vec<u16> = (0..12).map(|i| i * 5000).collect();
    h.extend(vals.iter().flat_map(|v| v.to_le_bytes()));
    std::fs::write(dir.join("b.nii"), &h).unwrap();
    let (v, notes) = io::read_volume(&dir.join("b.nii")).unwrap();
    assert_eq!(v.dims(), [3, 2, 2]);
    assert_eq!(v.spacing(), [0.25, 0.5, 4.0]);
    assert_eq!(v.voxel_type(), VoxelType::U16);
    match v.data() {
        VoxelData::U16(d) => assert_eq!(d, &vals),
        _ => unreachable!(),
    }
    assert!(notes.iter().any(|n| n.contains("NIfTI-2")), "{notes:?}");
}

#[test]
fn tiff_stack_with_imagej_spacing() {
    use tiff::encoder::{Rational, TiffEncoder, colortype};
    use tiff::tags::{ResolutionUnit, Tag};
    let dir = scratch("tif");
    let p = dir.join("s.tif");
    let (w, h, d) = (5u32, 4u32, 3usize);
    let mut all = Vec::new();
    {
        let f = std::fs::File::create(&p).unwrap();
        let mut enc = TiffEncoder::new(f).unwrap();
        for z in 0..d {
            let page: Vec<u16> = (0..w * h)
                .map(|i| (i as u16) * 7 + z as u16 * 1000)
                .collect();
            all.extend(page.iter().map(|&x| x as f32));
            let mut img = enc.new_image::<colortype::Gray16>(w, h).unwrap();
            img.encoder()
                .write_tag(
                    Tag::ImageDescription,
                    "ImageJ=1.54f\nimages=3\nslices=3\nunit=micron\nspacing=2.5\nloop=false\n",
                )
                .unwrap();
            img.resolution(ResolutionUnit::None, Rational { n: 4, d: 1 });
            img.write_data(&page).unwrap();
        }
    }
    let (v, notes) = io::read_volume(&p).unwrap();
    assert_eq!(v.dims(), [5, 4, 3]);
    assert_eq!(v.spacing(), [0.25, 0.25, 2.5]);
    assert_eq!(v.voxel_type(), VoxelType::U16);
    assert_eq!(values(&v), all);
    assert!(notes.iter().any(|n| n.contains("micron")), "{notes:?}");
}

#[test]
fn raw_gz_reads_like_raw() {
    let dir = scratch("rawgz");
    let v = generated("u16");
    let bytes: Vec<u8> = match v.data() {
        VoxelData::U16(d) => d.iter().flat_map(|x| x.to_le_bytes()).collect(),
        _ => unreachable!(),
    };
    std::fs::write(dir.join("v.raw"), &bytes).unwrap();
    std::fs::write(dir.join("v.raw.gz"), gz(&bytes)).unwrap();
    let desc = raw::RawDesc {
        dims: v.dims(),
        voxel_type: VoxelType::U16,
        spacing: v.spacing(),
    };
    for name in ["v.raw", "v.raw.gz"] {
        let back = raw::read_raw(&dir.join(name), desc).unwrap();
        assert_same(&v, &back);
    }
    // Extra data in the gzip stream is a size mismatch.
    let mut longer = bytes.clone();
    longer.extend([1, 2]);
    std::fs::write(dir.join("long.raw.gz"), gz(&longer)).unwrap();
    let e = raw::read_raw(&dir.join("long.raw.gz"), desc)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("long.raw.gz: data:") && e.contains("more data"),
        "{e}"
    );
    let e = raw::read_raw(
        &dir.join("v.raw.gz"),
        raw::RawDesc {
            dims: [37, 23, 12],
            ..desc
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("truncated") && e.contains("gzip stream"), "{e}");
}

#[test]
fn format_detection_by_magic_ignores_extension() {
    let dir = scratch("magic");
    let v = generated("u8");
    let p = dir.join("misnamed.dat");
    nrrd::write(&p, &v, false).unwrap();
    assert_eq!(io::detect_format(&p).unwrap(), io::Format::Nrrd);
    assert_same(&io::read_volume(&p).unwrap().0, &v);
    let m = dir.join("meta.hdr.txt");
    metaimage::write(&m, &v, false).unwrap();
    assert_eq!(io::detect_format(&m).unwrap(), io::Format::MetaImage);
}

#[test]
fn nifti1_hdr_img_pair() {
    let dir = scratch("nii-pair");
    let vals: Vec<u8> = (0..27).collect();
    let mut h = nifti1(&[3, 3, 3], 2, 8, [1.0, 2.0, 3.0], 0.0, 0.0, &[]);
    h.truncate(348);
    h[108..112].copy_from_slice(&0f32.to_le_bytes());
    h[344..348].copy_from_slice(b"ni1\0");
    std::fs::write(dir.join("p.hdr"), &h).unwrap();
    std::fs::write(dir.join("p.img"), &vals).unwrap();
    let (v, _) = io::read_volume(&dir.join("p.hdr")).unwrap();
    assert_eq!(v.dims(), [3, 3, 3]);
    assert_eq!(v.spacing(), [1.0, 2.0, 3.0]);
    assert_eq!(
        values(&v),
        vals.iter().map(|&x| x as f32).collect::<Vec<_>>()
    );
}
