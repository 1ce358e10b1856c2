//! Multi-channel stacks (issue 13 item 4): every reader with 2–4 channels against the
//! known samples of hand-made files, the NRRD channel writer round trip, 5 channels
//! refused by field, `read_volume` keeping channel 0 with a note, and the ray
//! caster's compositing rule (channels add as densities).

mod common;

use std::path::Path;

use common::{scratch, two_regions, values};
use sparsevol::core::camera::{Camera, Orbit};
use sparsevol::core::channels::{self, ChannelStyle, Channels};
use sparsevol::core::io;
use sparsevol::core::raycast::reference_image_channels;
use sparsevol::core::transfer::Interpolation;
use sparsevol::core::{TransferFunction, Volume, VoxelData, VoxelType};

const DIMS: [usize; 3] = [5, 4, 3];
const N: usize = 60;

/// Channel `c`'s known sample `i` (distinct in every channel and sample).
fn known(c: usize, i: usize) -> u16 {
    (c * 1000 + i * 7) as u16
}

fn interleaved_u16(channels: usize) -> Vec<u8> {
    let mut out = Vec::new();
    for i in 0..N {
        for c in 0..channels {
            out.extend_from_slice(&known(c, i).to_le_bytes());
        }
    }
    out
}

fn check_stack(ch: &Channels, channels: usize, what: &str) {
    assert_eq!(ch.len(), channels, "{what}");
    for (c, v) in ch.volumes().iter().enumerate() {
        assert_eq!(v.dims(), DIMS, "{what}");
        assert_eq!(v.voxel_type(), VoxelType::U16, "{what}");
        let want: Vec<f32> = (0..N).map(|i| known(c, i) as f32).collect();
        assert_eq!(values(v), want, "{what}: channel {c}");
    }
}

fn write(path: &Path, parts: &[&[u8]]) {
    std::fs::write(path, parts.concat()).unwrap();
}

#[test]
fn nrrd_vector_first_and_list_last_channels() {
    let dir = scratch("ch-nrrd");
    for channels in 2..=4 {
        // Interleaved: a `vector` axis first.
        let p = dir.join(format!("first{channels}.nrrd"));
        let head = format!(
            "NRRD0004\ntype: uint16\ndimension: 4\nsizes: {channels} 5 4 3\n\
             kinds: vector domain domain domain\nspacings: nan 0.5 1 2\nendian: little\n\
             encoding: raw\n\n"
        );
        write(&p, &[head.as_bytes(), &interleaved_u16(channels)]);
        let (ch, _) = io::read_channels(&p).unwrap();
        check_stack(&ch, channels, "vector first");
        assert_eq!(ch.first().spacing(), [0.5, 1.0, 2.0]);
        // Planar: a `list` axis after the spatial ones.
        let p = dir.join(format!("last{channels}.nrrd"));
        let head = format!(
            "NRRD0004\ntype: uint16\ndimension: 4\nsizes: 5 4 3 {channels}\n\
             kinds: domain domain domain list\nendian: little\nencoding: raw\n\n"
        );
        let planar: Vec<u8> = (0..channels)
            .flat_map(|c| (0..N).flat_map(move |i| known(c, i).to_le_bytes()))
            .collect();
        write(&p, &[head.as_bytes(), &planar]);
        let (ch, _) = io::read_channels(&p).unwrap();
        check_stack(&ch, channels, "list last");
        // Single-channel readers keep channel 0 and say so.
        let (v, notes) = io::read_volume(&p).unwrap();
        assert_eq!(values(&v), values(ch.first()));
        assert!(
            notes.iter().any(|n| n.contains("first 3-D volume")),
            "{notes:?}"
        );
        let (v, notes) = io::read_volume(&dir.join(format!("first{channels}.nrrd"))).unwrap();
        assert_eq!(values(&v), values(ch.first()));
        assert!(
            notes
                .iter()
                .any(|n| n.contains(&format!("{channels} channels: loaded channel 0"))),
            "{notes:?}"
        );
    }
    // Five channels: refused by field, first or last.
    let p = dir.join("five.nrrd");
    write(
        &p,
        &[
            b"NRRD0004\ntype: uint16\ndimension: 4\nsizes: 5 5 4 3\nkinds: vector domain domain domain\nencoding: raw\n\n",
            &interleaved_u16(5),
        ],
    );
    let e = io::read_channels(&p).unwrap_err().to_string();
    assert!(
        e.contains("five.nrrd: sizes: axis 0 (`vector`) has 5 channels; at most 4"),
        "{e}"
    );
    let p = dir.join("five-last.nrrd");
    write(
        &p,
        &[
            b"NRRD0004\ntype: uint16\ndimension: 4\nsizes: 5 4 3 5\nkinds: domain domain domain list\nencoding: raw\n\n",
            &interleaved_u16(5),
        ],
    );
    let e = io::read_channels(&p).unwrap_err().to_string();
    assert!(
        e.contains("five-last.nrrd: sizes: axis 3 (channels): 5 channels; at most 4"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn nrrd_channel_writer_round_trips() {
    let dir = scratch("ch-write");
    for channels in 2..=4 {
        let vols: Vec<Volume> = (0..channels)
            .map(|c| {
                let data = VoxelData::U16((0..N).map(|i| known(c, i)).collect());
                Volume::new(DIMS, [0.5, 1.0, 2.0], data).unwrap()
            })
            .collect();
        let ch = Channels::new(vols).unwrap();
        for gzip in [false, true] {
            let p = dir.join(format!("w{channels}{gzip}.nrrd"));
            io::nrrd::write_channels(&p, &ch, gzip).unwrap();
            let (back, _) = io::read_channels(&p).unwrap();
            check_stack(&back, channels, "written");
            assert_eq!(back.first().spacing(), [0.5, 1.0, 2.0]);
            let p = dir.join(format!("w{channels}{gzip}.mha"));
            io::metaimage::write_channels(&p, &ch, gzip).unwrap();
            let (back, _) = io::read_channels(&p).unwrap();
            check_stack(&back, channels, "written mha");
            assert_eq!(back.first().spacing(), [0.5, 1.0, 2.0]);
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn metaimage_element_number_of_channels() {
    let dir = scratch("ch-mha");
    for channels in 2..=4 {
        let p = dir.join(format!("m{channels}.mha"));
        let head = format!(
            "ObjectType = Image\nNDims = 3\nBinaryData = True\nDimSize = 5 4 3\n\
             ElementSpacing = 0.5 1 2\nElementNumberOfChannels = {channels}\n\
             ElementType = MET_USHORT\nElementDataFile = LOCAL\n"
        );
        write(&p, &[head.as_bytes(), &interleaved_u16(channels)]);
        let (ch, _) = io::read_channels(&p).unwrap();
        check_stack(&ch, channels, "mha");
        let (v, notes) = io::read_volume(&p).unwrap();
        assert_eq!(values(&v), values(ch.first()));
        assert!(
            notes.iter().any(|n| n.contains("loaded channel 0")),
            "{notes:?}"
        );
    }
    let p = dir.join("m5.mha");
    write(
        &p,
        &[
            b"ObjectType = Image\nNDims = 3\nDimSize = 5 4 3\nElementNumberOfChannels = 5\nElementType = MET_USHORT\nElementDataFile = LOCAL\n",
            &interleaved_u16(5),
        ],
    );
    for e in [
        io::read_channels(&p).unwrap_err().to_string(),
        io::read_volume(&p).unwrap_err().to_string(),
    ] {
        assert!(
            e.contains("m5.mha: ElementNumberOfChannels: 5 channels; at most 4"),
            "{e}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

fn imagej_tiff(path: &Path, channels: usize, slices: usize) {
    use tiff::encoder::{TiffEncoder, colortype};
    use tiff::tags::Tag;
    let f = std::fs::File::create(path).unwrap();
    let mut enc = TiffEncoder::new(f).unwrap();
    let desc = format!(
        "ImageJ=1.54f\nimages={}\nchannels={channels}\nslices={slices}\nhyperstack=true\n\
         mode=composite\nspacing=2\nloop=false\n",
        channels * slices
    );
    // ImageJ's order: channel fastest, then z.
    for z in 0..slices {
        for c in 0..channels {
            let page: Vec<u16> = (0..20).map(|i| known(c, z * 20 + i)).collect();
            let mut img = enc.new_image::<colortype::Gray16>(5, 4).unwrap();
            img.encoder()
                .write_tag(Tag::ImageDescription, desc.as_str())
                .unwrap();
            img.write_data(&page).unwrap();
        }
    }
}

#[test]
fn tiff_imagej_channels() {
    let dir = scratch("ch-tif");
    for channels in 2..=4 {
        let p = dir.join(format!("t{channels}.tif"));
        imagej_tiff(&p, channels, 3);
        let (ch, _) = io::read_channels(&p).unwrap();
        check_stack(&ch, channels, "tiff");
        assert_eq!(ch.first().spacing()[2], 2.0);
        let (v, notes) = io::read_volume(&p).unwrap();
        assert_eq!(values(&v), values(ch.first()));
        assert!(
            notes.iter().any(|n| n.contains("loaded channel 1")),
            "{notes:?}"
        );
    }
    let p = dir.join("t5.tif");
    imagej_tiff(&p, 5, 3);
    let e = io::read_channels(&p).unwrap_err().to_string();
    assert!(
        e.contains("t5.tif: ImageDescription: ImageJ channels=5: 5 channels; at most 4"),
        "{e}"
    );
    // Single-channel commands still read channel 1 of it.
    let (v, _) = io::read_volume(&p).unwrap();
    assert_eq!(
        values(&v),
        (0..N).map(|i| known(0, i) as f32).collect::<Vec<_>>()
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// A constant colour and opacity over the whole range.
fn flat(domain: (f32, f32), rgb: [f32; 3], alpha: f32) -> TransferFunction {
    let e = [rgb[0], rgb[1], rgb[2], alpha];
    TransferFunction::from_table(domain, vec![e, e], Interpolation::Linear)
}

/// Two homogeneous channels over the whole box: the ray caster's pixel equals the
/// emission–absorption of the summed densities, `C = (q₁+q₂)/(κ₁+κ₂)·(1 − e^{−(κ₁+κ₂)L})`,
/// on a ray straight down an axis (length L = the box's edge).
#[test]
fn channels_add_as_densities() {
    let d = [9usize, 9, 9];
    let mk = |x: u8| Volume::new(d, [1.0; 3], VoxelData::U8(vec![x; 729])).unwrap();
    let (a, b) = (mk(10), mk(20));
    let (ta, tb) = (
        flat((0.0, 255.0), [1.0, 0.0, 0.0], 0.1),
        flat((0.0, 255.0), [0.0, 0.0, 1.0], 0.3),
    );
    // Looking down z at the centre: straight through 8 units of both media.
    let cam = Camera::orbit(a.world_bounds(), Orbit::parse("0,0,2").unwrap(), 1.0);
    let img = reference_image_channels(&[(&a, &ta), (&b, &tb)], &cam, (9, 9), [0.0; 3]).unwrap();
    let p = img.get(4, 4);
    let (k1, k2) = (-(0.9f64).ln(), -(0.7f64).ln());
    let l = 8.0;
    let t = (-(k1 + k2) * l).exp();
    let want = [k1 / (k1 + k2) * (1.0 - t), 0.0, k2 / (k1 + k2) * (1.0 - t)];
    for c in 0..3 {
        assert!((p[c] as f64 - want[c]).abs() < 2e-3, "{p:?} vs {want:?}");
    }
    assert!((p[3] as f64 - (1.0 - t)).abs() < 2e-3, "{p:?}");
    // One channel alone gives the single-channel ray caster's pixel exactly.
    let one = reference_image_channels(&[(&a, &ta)], &cam, (9, 9), [0.0; 3]).unwrap();
    let single = sparsevol::core::raycast::reference_image(&a, &ta, &cam, 9, 9, [0.0; 3]).unwrap();
    assert_eq!(one, single);
}

/// Where the channels occupy different pixels, adding densities per sample is
/// napari's rule (each channel rendered alone, images added): the stack's image
/// equals the sum of the single-channel images (over a black background) to ≥ 50 dB.
#[test]
fn disjoint_channels_render_as_the_sum_of_their_images() {
    let ch = two_regions();
    let tfs: Vec<TransferFunction> = (0..2)
        .map(|c| {
            channels::channel_colormap(
                &ChannelStyle::default_for(c, 2, (0.0, 255.0)),
                (0.0, 255.0),
                256,
            )
            .unwrap()
        })
        .collect();
    let v = ch.volumes();
    let cam = Camera::orbit(v[0].world_bounds(), Orbit::parse("0,0,1.6").unwrap(), 1.5);
    let size = (60, 40);
    let both =
        reference_image_channels(&[(&v[0], &tfs[0]), (&v[1], &tfs[1])], &cam, size, [0.0; 3])
            .unwrap();
    let a = reference_image_channels(&[(&v[0], &tfs[0])], &cam, size, [0.0; 3]).unwrap();
    let b = reference_image_channels(&[(&v[1], &tfs[1])], &cam, size, [0.0; 3]).unwrap();
    let mut sum = a.clone();
    for (s, p) in sum.pixels.iter_mut().zip(&b.pixels) {
        for c in 0..4 {
            s[c] = (s[c] + p[c]).min(1.0);
        }
    }
    let psnr = sparsevol::core::metrics::psnr(&both.to_rgba8(), &sum.to_rgba8()).unwrap();
    assert!(psnr >= 50.0, "{psnr} dB");
    // Not vacuous: each channel alone lights pixels the other does not.
    let lit =
        |img: &sparsevol::core::raycast::Image| img.pixels.iter().filter(|p| p[3] > 0.05).count();
    assert!(
        lit(&a) > 50 && lit(&b) > 100 && lit(&both) > lit(&a) + 50,
        "{} {} {}",
        lit(&a),
        lit(&b),
        lit(&both)
    );
}
