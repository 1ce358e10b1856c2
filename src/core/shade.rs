//! Gradient shading with a headlight (Blinn–Phong), shared by the slicing shader
//! (`shaders/slice_common.glsl`, `shade_headlight`) and the ray caster, which is its
//! reference.
//!
//! # Model
//!
//! At a sample point `p` (voxel index coordinates) the gradient is taken by central
//! differences of the trilinear field, in voxel index space:
//! `g_a = (f(p + e_a) − f(p − e_a)) / 2`, with positions clamped to the grid (so at the
//! volume's faces it becomes a one-sided half difference — the atlas' ghost texels
//! replicate the face samples, which gives the same numbers). The normal is
//! `n = normalize(N · g)`, where `N` is [`NormalMatrix`] (`normal_from_voxel`): the
//! inverse transpose of the linear part of the voxel → world map, `diag(1/spacing)` for
//! a spacing diagonal. The light sits at the eye, so the light and view directions
//! coincide, `l = v = h` (the Blinn half vector). Lighting is two-sided (a volume has no
//! inside), and an index-space gradient whose length is at most [`ZERO_GRADIENT`] (in
//! texel units, i.e. the atlas' normalised values) gives `n = 0`, so only the ambient
//! term remains — no NaN:
//!
//! ```text
//! d = |n·l|,   rgb' = min(rgb · (k_a + k_d · d) + k_s · d^shininess, 1)
//! ```
//!
//! The shaded colour replaces the colormap's colour; the opacity is untouched (so the
//! opacity correction and relevance stay as they are).

use super::error::{Error, Result};

/// Index-space gradients at most this long (texel units per voxel) count as zero: the
/// sample gets the ambient term only.
pub const ZERO_GRADIENT: f32 = 1e-6;

/// The 3×3 matrix that turns an index-space gradient into a world-space one (rows):
/// the inverse transpose of the linear part of `world_from_voxel`. One named input, so
/// a general affine only has to supply a different matrix.
pub type NormalMatrix = [[f32; 3]; 3];

/// `normal_from_voxel` of a volume's voxel → world affine (rows of
/// [`crate::core::world::normal_matrix`]); equals [`normal_matrix_for_spacing`] for a
/// spacing diagonal.
pub fn normal_from_affine(world_from_voxel: &glam::DMat4) -> NormalMatrix {
    let m = crate::core::world::normal_matrix(world_from_voxel);
    [0, 1, 2].map(|r| m.row(r).to_array())
}

/// `normal_from_voxel` for a volume whose world map is the spacing diagonal.
pub fn normal_matrix_for_spacing(spacing: [f32; 3]) -> NormalMatrix {
    let mut m = [[0.0; 3]; 3];
    for a in 0..3 {
        m[a][a] = 1.0 / spacing[a];
    }
    m
}

/// Headlight Blinn–Phong coefficients.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Shading {
    /// Ambient coefficient `k_a` (0..=1).
    pub ambient: f32,
    /// Diffuse coefficient `k_d` (0..=1).
    pub diffuse: f32,
    /// Specular coefficient `k_s` (0..=1; white highlights).
    pub specular: f32,
    /// Specular exponent (1..=256).
    pub shininess: f32,
}

impl Default for Shading {
    /// VTK's volume-property defaults for a shaded volume are ambient 0.1, diffuse 0.7,
    /// specular 0.2, power 10; a slightly stronger ambient keeps flat regions readable.
    fn default() -> Self {
        Shading {
            ambient: 0.2,
            diffuse: 0.7,
            specular: 0.3,
            shininess: 20.0,
        }
    }
}

/// Largest specular exponent accepted.
pub const MAX_SHININESS: f32 = 256.0;

impl Shading {
    /// Checks every coefficient's range, naming the one out of range.
    pub fn validate(&self) -> Result<()> {
        for (name, x) in [
            ("ambient", self.ambient),
            ("diffuse", self.diffuse),
            ("specular", self.specular),
        ] {
            if !(0.0..=1.0).contains(&x) {
                return Err(Error::invalid(
                    name,
                    format!("{x}; must lie in 0..=1 (a lighting coefficient)"),
                ));
            }
        }
        if !(1.0..=MAX_SHININESS).contains(&self.shininess) {
            return Err(Error::invalid(
                "shininess",
                format!("{}; must lie in 1..={MAX_SHININESS}", self.shininess),
            ));
        }
        Ok(())
    }

    /// The shaded colour of straight colour `rgb` for an index-space gradient `g`
    /// (texel units), the normal matrix `n` and a light direction `l` (any length, any
    /// sign: two-sided). Same formula as `shade_headlight` in `slice_common.glsl`.
    pub fn shade(&self, rgb: [f32; 3], g: [f32; 3], n: &NormalMatrix, l: [f32; 3]) -> [f32; 3] {
        let w = [0, 1, 2].map(|r| n[r][0] * g[0] + n[r][1] * g[1] + n[r][2] * g[2]);
        let gl = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        let ll = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
        let g_len = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
        let d = if g_len > ZERO_GRADIENT && gl > 0.0 && ll > 0.0 {
            ((w[0] * l[0] + w[1] * l[1] + w[2] * l[2]) / (gl * ll))
                .abs()
                .min(1.0)
        } else {
            0.0
        };
        let spec = if d > 0.0 {
            self.specular * d.powf(self.shininess)
        } else {
            0.0
        };
        rgb.map(|c| (c * (self.ambient + self.diffuse * d) + spec).min(1.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_names_the_coefficient() {
        assert!(Shading::default().validate().is_ok());
        for (s, name) in [
            (
                Shading {
                    ambient: -0.1,
                    ..Default::default()
                },
                "ambient",
            ),
            (
                Shading {
                    diffuse: 1.5,
                    ..Default::default()
                },
                "diffuse",
            ),
            (
                Shading {
                    specular: f32::NAN,
                    ..Default::default()
                },
                "specular",
            ),
            (
                Shading {
                    shininess: 0.5,
                    ..Default::default()
                },
                "shininess",
            ),
        ] {
            let e = s.validate().unwrap_err().to_string();
            assert!(e.contains(name), "{e}");
        }
    }

    #[test]
    fn headlight_terms_and_zero_gradient() {
        let s = Shading {
            ambient: 0.25,
            diffuse: 0.5,
            specular: 0.125,
            shininess: 8.0,
        };
        let n = normal_matrix_for_spacing([1.0, 2.0, 4.0]);
        let rgb = [0.8, 0.4, 0.2];
        // Facing the light (either side): ambient + diffuse + specular.
        for g in [[0.0, 0.0, 0.5], [0.0, 0.0, -0.5]] {
            let c = s.shade(rgb, g, &n, [0.0, 0.0, 3.0]);
            for k in 0..3 {
                assert!((c[k] - (rgb[k] * 0.75 + 0.125).min(1.0)).abs() < 1e-6);
            }
        }
        // Edge-on: ambient only.
        let c = s.shade(rgb, [1.0, 0.0, 0.0], &n, [0.0, 0.0, 1.0]);
        assert!((0..3).all(|k| (c[k] - rgb[k] * 0.25).abs() < 1e-6));
        // Zero gradient: ambient only, finite.
        let c = s.shade(rgb, [0.0; 3], &n, [0.0, 0.0, 1.0]);
        assert!((0..3).all(|k| c[k].is_finite() && (c[k] - rgb[k] * 0.25).abs() < 1e-6));
        // The normal matrix acts: index gradient (1, 0, 0) with spacing 1 and
        // (0, 0, 4) with spacing 4 are both unit world gradients, at 45° to l.
        let l = [1.0, 0.0, 1.0];
        let a = s.shade(rgb, [1.0, 0.0, 0.0], &n, l);
        let b = s.shade(rgb, [0.0, 0.0, 4.0], &n, l);
        assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-6));
        let d = std::f32::consts::FRAC_1_SQRT_2;
        let want = rgb[0] * (0.25 + 0.5 * d) + 0.125 * d.powi(8);
        assert!((a[0] - want).abs() < 1e-6);
    }
}
