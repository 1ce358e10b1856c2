//! World space: the `world_from_voxel` affine every [`crate::core::Volume`] carries
//! (SPEC §13).
//!
//! The affine maps a sample index (i, j, k) to world coordinates. It is kept in f64
//! (`DMat4`): file headers give it in f64 text or f32/f64 binary, `convert` must write
//! it back exactly, and an oblique matrix with a large origin (scanner coordinates in
//! mm, hundreds from the grid) loses digits in f32 when it is inverted; the GPU gets an
//! f32 copy at the last step. Readers build it here: from direction columns and an
//! origin (NRRD, MetaImage, NIfTI sform) or from a NIfTI quaternion (qform).

use glam::{DMat3, DMat4, DVec3, DVec4, Mat3, Vec3};

use super::error::{Error, Result};

/// The affine of a grid with `spacing` and no rotation or origin: diag(sx, sy, sz, 1).
pub fn spacing_diagonal(spacing: [f32; 3]) -> DMat4 {
    DMat4::from_diagonal(DVec4::new(
        spacing[0] as f64,
        spacing[1] as f64,
        spacing[2] as f64,
        1.0,
    ))
}

/// The affine whose columns are the three direction vectors (world step per index
/// step on each axis) and whose translation is `origin` (the world position of
/// sample (0, 0, 0)).
pub fn from_columns(columns: [[f64; 3]; 3], origin: [f64; 3]) -> DMat4 {
    let c = columns.map(DVec3::from_array);
    DMat4::from_cols(
        c[0].extend(0.0),
        c[1].extend(0.0),
        c[2].extend(0.0),
        DVec3::from_array(origin).extend(1.0),
    )
}

/// The NIfTI-1 qform (method 2 of `nifti1.h`): rotation from the quaternion
/// (b, c, d) with a = sqrt(1 − b² − c² − d²), the third column negated when
/// `qfac` (pixdim[0]) is negative, columns scaled by `pixdim`, then `offset`.
pub fn from_nifti_quaternion(
    bcd: [f64; 3],
    offset: [f64; 3],
    pixdim: [f64; 3],
    qfac: f64,
) -> DMat4 {
    let [b, c, d] = bcd;
    // nifti1_io.c: a is clamped at 0 when b² + c² + d² exceeds 1 by rounding, and the
    // quaternion is renormalised then.
    let s = b * b + c * c + d * d;
    let (a, b, c, d) = if s > 1.0 {
        let n = s.sqrt();
        (0.0, b / n, c / n, d / n)
    } else {
        ((1.0 - s).sqrt(), b, c, d)
    };
    let r = DMat3::from_cols(
        DVec3::new(
            a * a + b * b - c * c - d * d,
            2.0 * (b * c + a * d),
            2.0 * (b * d - a * c),
        ),
        DVec3::new(
            2.0 * (b * c - a * d),
            a * a + c * c - b * b - d * d,
            2.0 * (c * d + a * b),
        ),
        DVec3::new(
            2.0 * (b * d + a * c),
            2.0 * (c * d - a * b),
            a * a + d * d - c * c - b * b,
        ),
    );
    let qfac = if qfac < 0.0 { -1.0 } else { 1.0 };
    let cols = [
        (r.x_axis * pixdim[0]).to_array(),
        (r.y_axis * pixdim[1]).to_array(),
        (r.z_axis * pixdim[2] * qfac).to_array(),
    ];
    from_columns(cols, offset)
}

/// Lengths of the three direction columns: the physical spacing per index axis.
pub fn column_lengths(m: &DMat4) -> [f64; 3] {
    [
        m.x_axis.truncate().length(),
        m.y_axis.truncate().length(),
        m.z_axis.truncate().length(),
    ]
}

/// Checks that `m` is a usable affine: every entry finite, the last row (0, 0, 0, 1),
/// the 3×3 part invertible (no zero or parallel direction columns). `field` names
/// the header field in the error.
pub fn validate(m: &DMat4, field: &str) -> Result<()> {
    let a = m.to_cols_array();
    if a.iter().any(|x| !x.is_finite()) {
        return Err(Error::invalid(
            field,
            format!("{}: an entry is not finite", format_rows(m)),
        ));
    }
    if m.row(3) != DVec4::W {
        return Err(Error::invalid(
            field,
            format!("{}: the last row must be 0 0 0 1", format_rows(m)),
        ));
    }
    let l = column_lengths(m);
    let lmax = l.iter().cloned().fold(0.0, f64::max);
    let det = DMat3::from_mat4(*m).determinant();
    // Relative to the column lengths: parallel columns give |det| ≪ l0·l1·l2.
    if lmax == 0.0 || det.abs() <= 1e-9 * l[0] * l[1] * l[2] || l.contains(&0.0) {
        return Err(Error::invalid(
            field,
            format!(
                "{}: the direction columns are zero or parallel (singular matrix)",
                format_rows(m)
            ),
        ));
    }
    Ok(())
}

/// True when `m` is diag(sx, sy, sz, 1) with positive entries: no rotation, no
/// mirror, no origin (the volumes of wave 1).
pub fn is_spacing_diagonal(m: &DMat4) -> bool {
    let d = [m.x_axis.x, m.y_axis.y, m.z_axis.z];
    *m == DMat4::from_diagonal(DVec4::new(d[0], d[1], d[2], 1.0)) && d.iter().all(|&x| x > 0.0)
}

/// The world bounding box of the 8 corners of a grid of `dims` samples under `m`.
pub fn bounds(m: &DMat4, dims: [usize; 3]) -> ([f64; 3], [f64; 3]) {
    let hi = dims.map(|n| (n - 1) as f64);
    let mut lo = DVec3::splat(f64::INFINITY);
    let mut up = DVec3::splat(f64::NEG_INFINITY);
    for c in 0..8 {
        let p = DVec3::new(
            if c & 1 != 0 { hi[0] } else { 0.0 },
            if c & 2 != 0 { hi[1] } else { 0.0 },
            if c & 4 != 0 { hi[2] } else { 0.0 },
        );
        let w = m.transform_point3(p);
        lo = lo.min(w);
        up = up.max(w);
    }
    (lo.to_array(), up.to_array())
}

/// The world position of voxel-space point `p` (sample index coordinates), computed in
/// f64 and rounded once. For a spacing diagonal this is exactly the f32 product
/// `p·s` of wave 1 (an f32 product is exact in f64, sums with 0 are exact).
#[inline]
pub fn world_point(m: &DMat4, p: Vec3) -> Vec3 {
    m.transform_point3(p.as_dvec3()).as_vec3()
}

/// The voxel-space point (sample index coordinates) of world point `w`. For a spacing
/// diagonal this is the f32 quotient `w / s` of wave 1, bit for bit.
pub fn voxel_point(m: &DMat4, w: Vec3) -> Vec3 {
    if is_spacing_diagonal(m) {
        return w / Vec3::new(m.x_axis.x as f32, m.y_axis.y as f32, m.z_axis.z as f32);
    }
    m.inverse().transform_point3(w.as_dvec3()).as_vec3()
}

/// True when `m` keeps orientation (det > 0); a mirror (det < 0) turns every winding
/// seen in world space around.
pub fn preserves_orientation(m: &DMat4) -> bool {
    DMat3::from_mat4(*m).determinant() > 0.0
}

/// The matrix that turns a gradient taken in voxel index space (per index step) into
/// the world gradient: the inverse transpose of the affine's linear part, `L⁻ᵀ`
/// (diag(1/s) for a spacing diagonal). Shading multiplies its index-space central
/// differences by this to get world normals; it is the one place that matrix is made.
pub fn normal_matrix(m: &DMat4) -> Mat3 {
    DMat3::from_mat4(*m).inverse().transpose().as_mat3()
}

/// The four rows of `m`, row-major (the layout of `info --json`).
pub fn rows(m: &DMat4) -> [[f64; 4]; 4] {
    [0, 1, 2, 3].map(|r| m.row(r).to_array())
}

/// `m` as `[[a b c d] [..] ..]`, one bracket per row.
pub fn format_rows(m: &DMat4) -> String {
    let r = rows(m);
    let row = |v: [f64; 4]| format!("[{} {} {} {}]", v[0], v[1], v[2], v[3]);
    format!("[{} {} {} {}]", row(r[0]), row(r[1]), row(r[2]), row(r[3]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_identity_and_a_quarter_turn() {
        let m = from_nifti_quaternion([0.0; 3], [1.0, 2.0, 3.0], [2.0, 3.0, 4.0], 1.0);
        assert_eq!(
            m,
            from_columns(
                [[2.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, 4.0]],
                [1.0, 2.0, 3.0]
            )
        );
        // 90° about z: b = c = 0, d = sin(45°); x goes to +y, y to −x; qfac −1 flips z.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let m = from_nifti_quaternion([0.0, 0.0, s], [0.0; 3], [1.0; 3], -1.0);
        let x = m.transform_vector3(DVec3::X);
        let y = m.transform_vector3(DVec3::Y);
        let z = m.transform_vector3(DVec3::Z);
        assert!((x - DVec3::Y).length() < 1e-12, "{x}");
        assert!((y + DVec3::X).length() < 1e-12, "{y}");
        assert!((z + DVec3::Z).length() < 1e-12, "{z}");
    }

    #[test]
    fn validation_names_singular_and_non_affine_matrices() {
        let ok = spacing_diagonal([1.0, 2.0, 3.0]);
        assert!(validate(&ok, "m").is_ok());
        assert!(is_spacing_diagonal(&ok));
        let flat = from_columns(
            [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
            [0.0; 3],
        );
        let e = validate(&flat, "space directions").unwrap_err().to_string();
        assert!(
            e.contains("space directions") && e.contains("singular"),
            "{e}"
        );
        let mut proj = ok;
        proj.x_axis.w = 1.0;
        assert!(
            validate(&proj, "m")
                .unwrap_err()
                .to_string()
                .contains("last row")
        );
        let mut nan = ok;
        nan.w_axis.x = f64::NAN;
        assert!(
            validate(&nan, "m")
                .unwrap_err()
                .to_string()
                .contains("finite")
        );
    }

    #[test]
    fn points_normals_and_orientation() {
        let d = spacing_diagonal([0.3, 1.7, 2.9]);
        let p = Vec3::new(3.1, -7.3, 11.9);
        let w = world_point(&d, p);
        assert_eq!(
            w,
            p * Vec3::new(0.3, 1.7, 2.9),
            "bit-exact on a spacing diagonal"
        );
        assert_eq!(voxel_point(&d, w), w / Vec3::new(0.3, 1.7, 2.9));
        assert!(preserves_orientation(&d));
        let m = from_columns(
            [[0.0, 2.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.5, -3.0]],
            [10.0, -4.0, 7.0],
        );
        assert!(!preserves_orientation(&m));
        let back = voxel_point(&m, world_point(&m, p));
        assert!((back - p).length() < 1e-5, "{back}");
        // A world plane's normal through the normal matrix: a field f(x) = g·x in
        // voxel space has world gradient L⁻ᵀ g; check against finite differences.
        let g = Vec3::new(0.7, -0.2, 1.3);
        let n = normal_matrix(&m) * g;
        let f = |w: Vec3| g.dot(voxel_point(&m, w));
        let h = 1e-2;
        let fd = Vec3::new(
            f(w + h * Vec3::X) - f(w),
            f(w + h * Vec3::Y) - f(w),
            f(w + h * Vec3::Z) - f(w),
        ) / h;
        assert!((fd - n).length() < 1e-2, "{fd} vs {n}");
        assert_eq!(
            normal_matrix(&spacing_diagonal([2.0, 4.0, 0.5])),
            Mat3::from_diagonal(Vec3::new(0.5, 0.25, 2.0))
        );
    }

    #[test]
    fn bounds_of_a_rotated_grid() {
        // Columns: x → +y (length 2), y → −x (length 1), z → z; origin (10, 0, 0).
        let m = from_columns(
            [[0.0, 2.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
            [10.0, 0.0, 0.0],
        );
        let (lo, hi) = bounds(&m, [3, 5, 2]);
        assert_eq!(lo, [6.0, 0.0, 0.0]);
        assert_eq!(hi, [10.0, 4.0, 1.0]);
        assert_eq!(rows(&m)[0], [0.0, -1.0, 0.0, 10.0]);
    }
}
