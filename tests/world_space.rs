//! World space (SPEC §13): each reader's `world_from_voxel`, `info --json` and the
//! round trip of a rotated, mirrored affine through `convert` (NRRD and MetaImage).

mod common;

use std::io::Read;
use std::path::Path;
use std::process::Command;

use common::{assert_same, scratch};
use glam::{DMat4, DVec3};
use sparsevol::core::io;
use sparsevol::core::world;

const CH2: &str = "/usr/share/mricron/templates/ch2.nii.gz";

fn cli(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_sparsevol"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The sform of a NIfTI-1 file read by hand from the header bytes (offsets of
/// `nifti1.h`: sform_code at 254, srow_x/y/z at 280/296/312), independently of the
/// reader under test.
fn sform_by_hand(path: &Path) -> (i16, [[f32; 4]; 3]) {
    let f = std::fs::File::open(path).unwrap();
    let mut head = vec![0u8; 348];
    flate2::read::GzDecoder::new(f)
        .read_exact(&mut head)
        .unwrap();
    let le = i32::from_le_bytes(head[0..4].try_into().unwrap()) == 348;
    let f32_at = |o: usize| {
        let b: [u8; 4] = head[o..o + 4].try_into().unwrap();
        if le {
            f32::from_le_bytes(b)
        } else {
            f32::from_be_bytes(b)
        }
    };
    let b: [u8; 2] = head[254..256].try_into().unwrap();
    let code = if le {
        i16::from_le_bytes(b)
    } else {
        i16::from_be_bytes(b)
    };
    let rows = [280, 296, 312].map(|o| [0, 1, 2, 3].map(|i| f32_at(o + 4 * i)));
    (code, rows)
}

#[test]
#[allow(clippy::needless_range_loop)] // (r, c) index two matrices of different types
fn ch2_matrix_is_the_header_sform() {
    let p = Path::new(CH2);
    assert!(
        p.exists(),
        "{CH2} is missing: install the mricron data (see README)"
    );
    let (code, rows) = sform_by_hand(p);
    assert!(
        code > 0,
        "ch2's sform_code is {code}; the test expects an sform"
    );
    let (v, _) = io::read_volume(p).unwrap();
    let m = world::rows(&v.world_from_voxel());
    for r in 0..3 {
        for c in 0..4 {
            assert_eq!(
                m[r][c], rows[r][c] as f64,
                "row {r} col {c}: {m:?} vs {rows:?}"
            );
        }
    }
    assert_eq!(m[3], [0.0, 0.0, 0.0, 1.0]);
    // Spacing keeps its meaning: the lengths of the direction columns.
    for a in 0..3 {
        let l = (0..3)
            .map(|r| (rows[r][a] as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        assert_eq!(v.spacing()[a], l as f32, "axis {a}");
    }
    // `info --json` gives the same rows.
    let (ok, out, err) = cli(&["info", "--input", CH2, "--json"]);
    assert!(ok, "{err}");
    let j: serde_json::Value = serde_json::from_str(&out).unwrap();
    let got: Vec<Vec<f64>> = serde_json::from_value(j["world_from_voxel"].clone()).unwrap();
    assert_eq!(got.len(), 4);
    for r in 0..4 {
        assert_eq!(got[r], m[r].to_vec(), "json row {r}");
    }
    assert_eq!(j["dims"], serde_json::json!(v.dims()));
    assert!(j["type"].is_string() && j["range"].is_array() && j["spacing"].is_array());
    // An sform is RAS+ by definition.
    assert_eq!(
        v.anatomical_space(),
        Some(sparsevol::core::anatomy::AnatomicalSpace::RAS)
    );
    assert_eq!(j["space"], "RAS");
}

/// A rotated (30° about z, then 20° about x), mirrored (z column negated), scaled
/// affine with an origin: nothing axis-aligned about it.
fn oblique() -> DMat4 {
    let r = glam::DMat3::from_rotation_x(20f64.to_radians())
        * glam::DMat3::from_rotation_z(30f64.to_radians());
    let cols = [
        (r.x_axis * 0.5).to_array(),
        (r.y_axis * 0.75).to_array(),
        (r.z_axis * -1.25).to_array(),
    ];
    world::from_columns(cols, [-90.25, 126.5, -72.0])
}

fn oblique_volume() -> sparsevol::core::Volume {
    let dims = [5, 4, 3];
    let data: Vec<u16> = (0..60).map(|i| (i * 997 % 4096) as u16).collect();
    let mut v = sparsevol::core::Volume::new(dims, [1.0; 3], sparsevol::core::VoxelData::U16(data))
        .unwrap();
    v.set_world_from_voxel(oblique()).unwrap();
    v
}

fn assert_close(a: &DMat4, b: &DMat4, tol: f64) {
    let (x, y) = (a.to_cols_array(), b.to_cols_array());
    for i in 0..16 {
        assert!((x[i] - y[i]).abs() <= tol, "entry {i}: {a} vs {b}");
    }
}

#[test]
fn oblique_affine_survives_convert_through_nrrd_and_metaimage() {
    let dir = scratch("world-rt");
    let v = oblique_volume();
    assert!(world::validate(&v.world_from_voxel(), "m").is_ok());
    assert!(
        v.world_from_voxel().determinant() < 0.0,
        "the test affine mirrors"
    );
    let src = dir.join("src.nrrd");
    io::nrrd::write(&src, &v, false).unwrap();
    let text = String::from_utf8_lossy(&std::fs::read(&src).unwrap()).into_owned();
    assert!(text.contains("space directions: (") && text.contains("space origin: ("));
    let (back, _) = io::read_volume(&src).unwrap();
    assert_eq!(
        back.world_from_voxel(),
        v.world_from_voxel(),
        "NRRD is bit-exact"
    );
    assert_same(&v, &back);
    for out in ["a.mha", "b.nrrd"] {
        let o = dir.join(out);
        let (ok, _, err) = cli(&[
            "convert",
            "--input",
            src.to_str().unwrap(),
            "--out",
            o.to_str().unwrap(),
        ]);
        assert!(ok, "{err}");
        let (c, _) = io::read_volume(&o).unwrap();
        assert_same(&v, &c);
        // MetaImage stores unit directions × spacing: equal up to rounding.
        assert_close(&c.world_from_voxel(), &v.world_from_voxel(), 1e-12);
        if out.ends_with("nrrd") {
            assert_eq!(c.world_from_voxel(), v.world_from_voxel());
        }
        // NRRD → MetaImage → NRRD keeps it too.
        let again = dir.join(format!("{out}.again.nrrd"));
        let (ok, _, err) = cli(&[
            "convert",
            "--input",
            o.to_str().unwrap(),
            "--out",
            again.to_str().unwrap(),
        ]);
        assert!(ok, "{err}");
        let (c2, _) = io::read_volume(&again).unwrap();
        assert_close(&c2.world_from_voxel(), &v.world_from_voxel(), 1e-12);
    }
    // The MetaImage header names the fields.
    let mha = String::from_utf8_lossy(&std::fs::read(dir.join("a.mha")).unwrap()).into_owned();
    assert!(
        mha.contains("TransformMatrix = ") && mha.contains("Offset = "),
        "{mha}"
    );
}

#[test]
fn spacing_only_volumes_keep_the_wave1_headers() {
    let dir = scratch("world-diag");
    let v = common::generated("u8");
    assert!(world::is_spacing_diagonal(&v.world_from_voxel()));
    let p = dir.join("d.nrrd");
    io::nrrd::write(&p, &v, false).unwrap();
    let t = String::from_utf8_lossy(&std::fs::read(&p).unwrap()).into_owned();
    assert!(
        t.contains("spacings: ") && !t.contains("space directions"),
        "{t}"
    );
    let p = dir.join("d.mha");
    io::metaimage::write(&p, &v, false).unwrap();
    let t = String::from_utf8_lossy(&std::fs::read(&p).unwrap()).into_owned();
    assert!(!t.contains("TransformMatrix"), "{t}");
    let (back, _) = io::read_volume(&p).unwrap();
    assert_eq!(back.world_from_voxel(), v.world_from_voxel());
}

#[test]
fn metaimage_transform_matrix_is_per_axis_directions() {
    // ITK order: the first three values are index axis 0's direction. Axis 0 → +y,
    // axis 1 → −x, axis 2 → z; spacing 2 1 3; Offset 10 20 30.
    let dir = scratch("world-mha");
    let p = dir.join("t.mha");
    let mut bytes = b"ObjectType = Image\nNDims = 3\nDimSize = 2 2 2\nElementType = MET_UCHAR\n\
        TransformMatrix = 0 1 0 -1 0 0 0 0 1\nOffset = 10 20 30\nElementSpacing = 2 1 3\n\
        ElementDataFile = LOCAL\n"
        .to_vec();
    bytes.extend([0u8; 8]);
    std::fs::write(&p, bytes).unwrap();
    let (v, _) = io::read_volume(&p).unwrap();
    let m = v.world_from_voxel();
    assert_eq!(m.transform_point3(DVec3::X), DVec3::new(10.0, 22.0, 30.0));
    assert_eq!(m.transform_point3(DVec3::Y), DVec3::new(9.0, 20.0, 30.0));
    assert_eq!(m.transform_point3(DVec3::Z), DVec3::new(10.0, 20.0, 33.0));
    assert_eq!(v.spacing(), [2.0, 1.0, 3.0]);
}

#[test]
fn nrrd_singular_directions_are_refused_by_field() {
    let dir = scratch("world-bad");
    let p = dir.join("s.nrrd");
    let mut bytes = b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\n\
        space directions: (1,0,0) (2,0,0) (0,0,1)\nencoding: raw\n\n"
        .to_vec();
    bytes.extend([0u8; 8]);
    std::fs::write(&p, bytes).unwrap();
    let e = io::read_volume(&p).unwrap_err().to_string();
    assert!(
        e.contains("space directions") && e.contains("singular"),
        "{e}"
    );
}

#[test]
fn nifti_qform_is_used_when_there_is_no_sform() {
    // A hand-built NIfTI-1 header (nifti1.h offsets): qform_code 1, sform_code 0, a
    // quarter turn about z (d = sin 45°), qfac −1, pixdim 2 3 4, qoffset 1 2 3.
    let mut h = vec![0u8; 352];
    let put_i16 = |h: &mut Vec<u8>, o: usize, v: i16| h[o..o + 2].copy_from_slice(&v.to_le_bytes());
    let put_f32 = |h: &mut Vec<u8>, o: usize, v: f32| h[o..o + 4].copy_from_slice(&v.to_le_bytes());
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    for (i, d) in [3i16, 2, 2, 2, 1, 1, 1, 1].into_iter().enumerate() {
        put_i16(&mut h, 40 + 2 * i, d);
    }
    put_i16(&mut h, 70, 2); // uint8
    put_i16(&mut h, 72, 8);
    for (i, p) in [-1.0f32, 2.0, 3.0, 4.0].into_iter().enumerate() {
        put_f32(&mut h, 76 + 4 * i, p);
    }
    put_f32(&mut h, 108, 352.0);
    put_i16(&mut h, 252, 1);
    put_f32(&mut h, 264, std::f32::consts::FRAC_1_SQRT_2);
    for (i, o) in [1.0f32, 2.0, 3.0].into_iter().enumerate() {
        put_f32(&mut h, 268 + 4 * i, o);
    }
    h[344..348].copy_from_slice(b"n+1\0");
    h.extend([0u8; 8]);
    let dir = scratch("world-qform");
    let p = dir.join("q.nii");
    std::fs::write(&p, h).unwrap();
    let (v, notes) = io::read_volume(&p).unwrap();
    let m = v.world_from_voxel();
    let o = DVec3::new(1.0, 2.0, 3.0);
    for (axis, want) in [
        (DVec3::X, DVec3::new(0.0, 2.0, 0.0)),
        (DVec3::Y, DVec3::new(-3.0, 0.0, 0.0)),
        (DVec3::Z, DVec3::new(0.0, 0.0, -4.0)),
    ] {
        let got = m.transform_point3(axis) - o;
        assert!(
            (got - want).length() < 1e-6,
            "{axis}: {got} vs {want} ({notes:?})"
        );
    }
    assert!(m.determinant() < 0.0, "qfac −1 mirrors");
    assert!((v.spacing()[0] - 2.0).abs() < 1e-6 && (v.spacing()[2] - 4.0).abs() < 1e-6);
}

#[test]
fn anatomical_spaces_are_read_and_written() {
    use sparsevol::core::anatomy::AnatomicalSpace;
    let dir = scratch("world-space");
    let nrrd = |name: &str, space: &str| {
        let p = dir.join(name);
        let mut bytes = format!(
            "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\n{space}\
             space directions: (1,0,0) (0,1,0) (0,0,1)\nencoding: raw\n\n"
        )
        .into_bytes();
        bytes.extend([0u8; 8]);
        std::fs::write(&p, bytes).unwrap();
        io::read_volume(&p).unwrap().0
    };
    let ras = nrrd("ras.nrrd", "space: right-anterior-superior\n");
    assert_eq!(ras.anatomical_space(), Some(AnatomicalSpace::RAS));
    assert_eq!(
        nrrd("lps.nrrd", "space: LPS\n").anatomical_space(),
        Some(AnatomicalSpace::LPS)
    );
    assert_eq!(
        nrrd("xyz.nrrd", "space: scanner-xyz\n").anatomical_space(),
        None
    );
    assert_eq!(
        nrrd("none.nrrd", "space dimension: 3\n").anatomical_space(),
        None
    );
    // Written back as `space:` (even for an identity affine) and read again.
    let p = dir.join("back.nrrd");
    io::nrrd::write(&p, &ras, false).unwrap();
    let t = String::from_utf8_lossy(&std::fs::read(&p).unwrap()).into_owned();
    assert!(
        t.contains("space: right-anterior-superior\n") && !t.contains("space dimension"),
        "{t}"
    );
    assert_eq!(
        io::read_volume(&p).unwrap().0.anatomical_space(),
        Some(AnatomicalSpace::RAS)
    );
    // To MetaImage (ITK's LPS world): x and y negated, the orientation code written.
    let p = dir.join("ras.mha");
    io::metaimage::write(&p, &ras, false).unwrap();
    let t = String::from_utf8_lossy(&std::fs::read(&p).unwrap()).into_owned();
    assert!(t.contains("AnatomicalOrientation = LPI\n"), "{t}");
    let (lps, _) = io::read_volume(&p).unwrap();
    assert_eq!(lps.anatomical_space(), Some(AnatomicalSpace::LPS));
    assert_eq!(
        lps.world_from_voxel(),
        DMat4::from_diagonal(glam::DVec4::new(-1.0, -1.0, 1.0, 1.0))
    );
    // MetaImage: a valid AnatomicalOrientation marks ITK's LPS world; a bad one none.
    let mha = |name: &str, orient: &str| {
        let p = dir.join(name);
        let mut bytes = format!(
            "ObjectType = Image\nNDims = 3\nDimSize = 2 2 2\nElementType = MET_UCHAR\n\
             AnatomicalOrientation = {orient}\nElementDataFile = LOCAL\n"
        )
        .into_bytes();
        bytes.extend([0u8; 8]);
        std::fs::write(&p, bytes).unwrap();
        io::read_volume(&p).unwrap().0.anatomical_space()
    };
    assert_eq!(mha("rai.mha", "RAI"), Some(AnatomicalSpace::LPS));
    assert_eq!(mha("bad.mha", "???"), None);
}
