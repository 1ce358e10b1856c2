//! The integrand over a volume: trilinear interpolation specialised per voxel type (one
//! type dispatch per image, not per fetch) and the colormap turned into emission and
//! absorption per unit length. Same numbers as [`Volume::trilinear`] and
//! [`TransferFunction::lookup`], up to rounding.

use super::integrate::Sample;
use crate::core::shade::{NormalMatrix, Shading};
use crate::core::transfer::{Interpolation, TransferFunction};
use crate::core::volume::Volume;

/// Largest opacity we turn into an absorption (keeps `κ` finite).
pub const MAX_ALPHA: f32 = 1.0 - 1e-6;

/// Stored samples of one voxel type.
pub trait Voxels: Sync {
    /// Sample `i` in data units.
    fn get(&self, i: usize) -> f32;
}

impl Voxels for [u8] {
    #[inline]
    fn get(&self, i: usize) -> f32 {
        self[i] as f32
    }
}

impl Voxels for [u16] {
    #[inline]
    fn get(&self, i: usize) -> f32 {
        self[i] as f32
    }
}

impl Voxels for [f32] {
    #[inline]
    fn get(&self, i: usize) -> f32 {
        self[i]
    }
}

/// Emission and absorption at any point of a volume under a colormap.
pub struct Field<'a, V: ?Sized> {
    data: &'a V,
    dims: [usize; 3],
    table: &'a [[f32; 4]],
    lo: f32,
    /// Table positions per data unit.
    scale: f32,
    last: f32,
    nearest: bool,
    inv_d0: f32,
    /// Data units per atlas texel unit ([`Volume::texel_to_value`]): gradients are
    /// shaded in texel units, as the GPU takes them from the atlas.
    texel_scale: f32,
}

impl<'a, V: Voxels + ?Sized> Field<'a, V> {
    /// The field of `volume` (whose samples are `data`) under `tf`.
    pub fn new(volume: &Volume, data: &'a V, tf: &'a TransferFunction) -> Self {
        let (lo, hi) = tf.domain();
        let table = tf.table();
        let last = (table.len() - 1) as f32;
        Field {
            data,
            dims: volume.dims(),
            table,
            lo,
            scale: last / (hi - lo),
            last,
            nearest: tf.interpolation() == Interpolation::Nearest,
            inv_d0: 1.0 / tf.unit_distance(volume.spacing()),
            texel_scale: volume.texel_to_value().0,
        }
    }

    /// Trilinear interpolation at `p` in sample coordinates, clamped to the grid.
    #[inline]
    pub fn trilinear(&self, p: [f32; 3]) -> f32 {
        let [nx, ny, nz] = self.dims;
        let axis = |x: f32, n: usize| {
            let x = x.clamp(0.0, (n - 1) as f32);
            let i = (x as usize).min(n - 2);
            (i, x - i as f32)
        };
        let (i, fx) = axis(p[0], nx);
        let (j, fy) = axis(p[1], ny);
        let (k, fz) = axis(p[2], nz);
        let b = i + nx * (j + ny * k);
        let (sy, sz) = (nx, nx * ny);
        let d = self.data;
        let c000 = d.get(b);
        let c100 = d.get(b + 1);
        let c010 = d.get(b + sy);
        let c110 = d.get(b + sy + 1);
        let c001 = d.get(b + sz);
        let c101 = d.get(b + sz + 1);
        let c011 = d.get(b + sz + sy);
        let c111 = d.get(b + sz + sy + 1);
        let x00 = c000 + fx * (c100 - c000);
        let x10 = c010 + fx * (c110 - c010);
        let x01 = c001 + fx * (c101 - c001);
        let x11 = c011 + fx * (c111 - c011);
        let y0 = x00 + fy * (x10 - x00);
        let y1 = x01 + fy * (x11 - x01);
        y0 + fz * (y1 - y0)
    }

    /// Straight RGBA of the colormap at data value `v`.
    #[inline]
    pub fn lookup(&self, v: f32) -> [f32; 4] {
        let x = ((v - self.lo) * self.scale).clamp(0.0, self.last);
        if self.nearest {
            return self.table[x.round() as usize];
        }
        let i = (x as usize).min(self.table.len() - 2);
        let f = x - i as f32;
        let (a, b) = (self.table[i], self.table[i + 1]);
        [0, 1, 2, 3].map(|c| a[c] + f * (b[c] - a[c]))
    }

    /// Index-space gradient at `p` by central differences of the (clamped) trilinear
    /// field one sample apart, in texel units ([`crate::core::shade`]).
    #[inline]
    pub fn gradient(&self, p: [f32; 3]) -> [f32; 3] {
        let k = 0.5 / self.texel_scale;
        [0, 1, 2].map(|a| {
            let (mut hi, mut lo) = (p, p);
            hi[a] += 1.0;
            lo[a] -= 1.0;
            (self.trilinear(hi) - self.trilinear(lo)) * k
        })
    }

    /// [`Field::sample`] with the colour lit by `shading` (the headlight along `light`,
    /// world units; `n` the normal matrix). Transparent samples skip the gradient.
    #[inline]
    pub fn sample_shaded(
        &self,
        p: [f32; 3],
        shading: &Shading,
        n: &NormalMatrix,
        light: [f32; 3],
    ) -> Sample {
        let [r, g, b, a] = self.lookup(self.trilinear(p));
        let kappa = -(-a.min(MAX_ALPHA)).ln_1p() * self.inv_d0;
        if kappa <= 0.0 {
            return Sample {
                q: [0.0; 3],
                kappa: 0.0,
            };
        }
        let [r, g, b] = shading.shade([r, g, b], self.gradient(p), n, light);
        Sample {
            q: [(r * kappa) as f64, (g * kappa) as f64, (b * kappa) as f64],
            kappa: kappa as f64,
        }
    }

    /// Emission `rgb·κ` and absorption `κ = −ln(1 − α)/d0` at `p` (sample coordinates).
    #[inline]
    pub fn sample(&self, p: [f32; 3]) -> Sample {
        let [r, g, b, a] = self.lookup(self.trilinear(p));
        let kappa = -(-a.min(MAX_ALPHA)).ln_1p() * self.inv_d0;
        Sample {
            q: [(r * kappa) as f64, (g * kappa) as f64, (b * kappa) as f64],
            kappa: kappa as f64,
        }
    }
}

/// What the image loop integrates: emission and absorption at a point, and (for MIP /
/// minIP) the interpolated value and its colour.
pub trait Integrand: Sync {
    /// Emission and absorption at `p` (sample coordinates).
    fn sample(&self, p: [f32; 3]) -> Sample;
    /// The value a projection compares at `p`.
    fn value(&self, p: [f32; 3]) -> f32;
    /// Straight RGBA of a projection's value.
    fn colour(&self, v: f32) -> [f32; 4];
    /// [`Integrand::sample`] with the colour lit by the headlight (see
    /// [`Field::sample_shaded`]).
    fn sample_shaded(
        &self,
        p: [f32; 3],
        shading: &Shading,
        n: &NormalMatrix,
        light: [f32; 3],
    ) -> Sample;
}

impl<V: Voxels + ?Sized> Integrand for Field<'_, V> {
    #[inline]
    fn sample(&self, p: [f32; 3]) -> Sample {
        Field::sample(self, p)
    }
    #[inline]
    fn value(&self, p: [f32; 3]) -> f32 {
        self.trilinear(p)
    }
    #[inline]
    fn colour(&self, v: f32) -> [f32; 4] {
        self.lookup(v)
    }
    #[inline]
    fn sample_shaded(
        &self,
        p: [f32; 3],
        shading: &Shading,
        n: &NormalMatrix,
        light: [f32; 3],
    ) -> Sample {
        Field::sample_shaded(self, p, shading, n, light)
    }
}

/// The channels of a stack, each under its own colormap, added as densities
/// (see [`crate::core::channels`]): `κ = Σ κ_c`, `q = Σ q_c`.
pub struct MultiField<'a, V: ?Sized> {
    pub fields: Vec<Field<'a, V>>,
}

impl<V: Voxels + ?Sized> Integrand for MultiField<'_, V> {
    #[inline]
    fn sample(&self, p: [f32; 3]) -> Sample {
        self.added(|f| f.sample(p))
    }
    /// Projections of several channels are refused before rendering
    /// ([`super::Scene::render`]); channel 0's value.
    #[inline]
    fn value(&self, p: [f32; 3]) -> f32 {
        self.fields[0].trilinear(p)
    }
    #[inline]
    fn colour(&self, v: f32) -> [f32; 4] {
        self.fields[0].lookup(v)
    }
    /// Each channel lit by its own gradient, then added as densities.
    fn sample_shaded(
        &self,
        p: [f32; 3],
        shading: &Shading,
        n: &NormalMatrix,
        light: [f32; 3],
    ) -> Sample {
        self.added(|f| f.sample_shaded(p, shading, n, light))
    }
}

impl<V: Voxels + ?Sized> MultiField<'_, V> {
    /// The channels' samples `each` gives, added as densities.
    #[inline]
    fn added(&self, each: impl Fn(&Field<'_, V>) -> Sample) -> Sample {
        let mut s = Sample {
            q: [0.0; 3],
            kappa: 0.0,
        };
        for f in &self.fields {
            let c = each(f);
            for k in 0..3 {
                s.q[k] += c.q[k];
            }
            s.kappa += c.kappa;
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::transfer::ControlPoint;
    use crate::core::volume::VoxelData;

    #[test]
    fn gradient_is_central_differences_in_texel_units_clamped_at_the_faces() {
        let n = [6usize, 5, 4];
        let mut d = Vec::new();
        for k in 0..n[2] {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    d.push((3 * i + 5 * j + 7 * k) as u16);
                }
            }
        }
        let v = Volume::new(n, [1.0; 3], VoxelData::U16(d.clone())).unwrap();
        let tf = TransferFunction::from_points(
            &[
                ControlPoint {
                    value: 0.0,
                    rgba: [1.0; 4],
                },
                ControlPoint {
                    value: 100.0,
                    rgba: [1.0; 4],
                },
            ],
            16,
        )
        .unwrap();
        let f = Field::new(&v, d.as_slice(), &tf);
        let t = 65535.0;
        let g = f.gradient([2.5, 1.5, 1.25]);
        for (a, want) in [3.0, 5.0, 7.0].into_iter().enumerate() {
            assert!((g[a] - want / t).abs() < 1e-9, "{g:?}");
        }
        // On the x = 0 face the lower sample clamps: a one-sided half difference.
        let g = f.gradient([0.0, 2.0, 2.0]);
        assert!((g[0] - 1.5 / t).abs() < 1e-9, "{g:?}");
        // Shading a constant region: zero gradient, ambient only, finite.
        let c = Volume::new([3, 3, 3], [1.0; 3], VoxelData::U8(vec![50; 27])).unwrap();
        let cd = vec![50u8; 27];
        let fc = Field::new(&c, cd.as_slice(), &tf);
        assert_eq!(fc.gradient([1.0, 1.0, 1.0]), [0.0; 3]);
        let s = Shading::default();
        let n = crate::core::shade::normal_matrix_for_spacing([1.0; 3]);
        let q = fc.sample_shaded([1.0, 1.0, 1.0], &s, &n, [0.0, 0.0, 1.0]);
        let plain = fc.sample([1.0, 1.0, 1.0]);
        assert!(q.q.iter().all(|x| x.is_finite()));
        assert!((q.kappa - plain.kappa).abs() < 1e-12);
        let want = plain.q[0] * s.ambient as f64;
        assert!((q.q[0] - want).abs() < 1e-5 * want.max(1.0), "{q:?} {want}");
    }

    #[test]
    fn matches_volume_trilinear_and_colormap_lookup() {
        let data: Vec<u16> = (0..5 * 4 * 3).map(|i| (i * 7919 % 1000) as u16).collect();
        let v = Volume::new([5, 4, 3], [1.0, 0.5, 2.0], VoxelData::U16(data.clone())).unwrap();
        let tf = TransferFunction::from_points(
            &[
                ControlPoint {
                    value: 100.0,
                    rgba: [0.0, 0.2, 0.4, 0.0],
                },
                ControlPoint {
                    value: 900.0,
                    rgba: [1.0, 0.5, 0.0, 0.8],
                },
            ],
            64,
        )
        .unwrap();
        let field = Field::new(&v, data.as_slice(), &tf);
        let mut x = 0.123f32;
        for _ in 0..500 {
            // Points inside and outside the grid (clamped).
            x = (x * 997.0 + 0.31).fract();
            let p = [
                x * 6.0 - 0.5,
                (x * 13.0).fract() * 5.0 - 0.5,
                (x * 29.0).fract() * 4.0 - 0.5,
            ];
            let (a, b) = (field.trilinear(p), v.trilinear(p));
            assert!(
                (a - b).abs() <= 1e-3 * b.abs().max(1.0),
                "{p:?}: {a} vs {b}"
            );
            let (ca, cb) = (field.lookup(a), tf.lookup(a));
            for c in 0..4 {
                assert!((ca[c] - cb[c]).abs() < 1e-4, "{ca:?} vs {cb:?}");
            }
        }
        // κ reproduces the opacity over d0: 1 − e^{−κ d0} = α.
        let s = field.sample([2.5, 1.5, 1.0]);
        let alpha = tf.lookup(v.trilinear([2.5, 1.5, 1.0]))[3] as f64;
        let d0 = tf.unit_distance(v.spacing()) as f64;
        assert!((1.0 - (-s.kappa * d0).exp() - alpha).abs() < 1e-5);
    }
}
