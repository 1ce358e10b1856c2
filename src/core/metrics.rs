//! Image comparison: PSNR over the RGB channels and SSIM on luma, for comparing the
//! ray caster's modes with each other and the GPU path with the software reference.

use image::RgbaImage;

use super::error::{Error, Result};

fn same_size(a: &RgbaImage, b: &RgbaImage) -> Result<()> {
    if a.dimensions() != b.dimensions() {
        return Err(Error::invalid(
            "image sizes",
            format!("{:?} vs {:?}", a.dimensions(), b.dimensions()),
        ));
    }
    if a.width() == 0 || a.height() == 0 {
        return Err(Error::invalid("image sizes", "empty image"));
    }
    Ok(())
}

/// Mean squared error over the R, G and B channels, in 8-bit units squared.
pub fn mse(a: &RgbaImage, b: &RgbaImage) -> Result<f64> {
    same_size(a, b)?;
    let sum: f64 = a
        .pixels()
        .zip(b.pixels())
        .map(|(p, q)| {
            (0..3)
                .map(|c| {
                    let d = p[c] as f64 - q[c] as f64;
                    d * d
                })
                .sum::<f64>()
        })
        .sum();
    Ok(sum / (3.0 * a.width() as f64 * a.height() as f64))
}

/// Peak signal-to-noise ratio in dB over R, G, B with peak 255; infinite for identical
/// images.
pub fn psnr(a: &RgbaImage, b: &RgbaImage) -> Result<f64> {
    let m = mse(a, b)?;
    Ok(if m == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / m).log10()
    })
}

/// Mean structural similarity (Wang et al. 2004) on luma (Rec. 601 weights), with an
/// 11×11 Gaussian window of σ = 1.5 and the usual constants `K1 = 0.01`, `K2 = 0.03`;
/// the window is clipped at the borders. 1 for identical images.
pub fn ssim(a: &RgbaImage, b: &RgbaImage) -> Result<f64> {
    same_size(a, b)?;
    let (w, h) = (a.width() as usize, a.height() as usize);
    let luma = |img: &RgbaImage| -> Vec<f64> {
        img.pixels()
            .map(|p| 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64)
            .collect()
    };
    let (x, y) = (luma(a), luma(b));
    let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
    let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
    let xy: Vec<f64> = x.iter().zip(&y).map(|(u, v)| u * v).collect();
    let kernel: Vec<f64> = (-5i32..=5)
        .map(|i| (-(i * i) as f64 / (2.0 * 1.5 * 1.5)).exp())
        .collect();
    // Separable weighted mean with border renormalisation.
    let blur = |src: &[f64]| -> Vec<f64> {
        let pass = |src: &[f64], horizontal: bool| -> Vec<f64> {
            let mut out = vec![0.0; w * h];
            for j in 0..h {
                for i in 0..w {
                    let (mut s, mut n) = (0.0, 0.0);
                    for (k, &g) in kernel.iter().enumerate() {
                        let o = k as isize - 5;
                        let (ii, jj) = if horizontal {
                            (i as isize + o, j as isize)
                        } else {
                            (i as isize, j as isize + o)
                        };
                        if ii >= 0 && jj >= 0 && (ii as usize) < w && (jj as usize) < h {
                            s += g * src[jj as usize * w + ii as usize];
                            n += g;
                        }
                    }
                    out[j * w + i] = s / n;
                }
            }
            out
        };
        pass(&pass(src, true), false)
    };
    let (mx, my, mxx, myy, mxy) = (blur(&x), blur(&y), blur(&xx), blur(&yy), blur(&xy));
    let (c1, c2) = ((0.01f64 * 255.0).powi(2), (0.03f64 * 255.0).powi(2));
    let total: f64 = (0..w * h)
        .map(|i| {
            let (ux, uy) = (mx[i], my[i]);
            let vx = (mxx[i] - ux * ux).max(0.0);
            let vy = (myy[i] - uy * uy).max(0.0);
            let cov = mxy[i] - ux * uy;
            ((2.0 * ux * uy + c1) * (2.0 * cov + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))
        })
        .sum();
    Ok(total / (w * h) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn psnr_of_a_known_error_and_ssim_bounds() {
        let a = RgbaImage::from_pixel(8, 8, image::Rgba([100, 100, 100, 255]));
        let mut b = a.clone();
        assert_eq!(psnr(&a, &b).unwrap(), f64::INFINITY);
        assert!((ssim(&a, &b).unwrap() - 1.0).abs() < 1e-12);
        // Every channel off by 5: MSE 25, PSNR = 10 log10(255²/25).
        for p in b.pixels_mut() {
            *p = image::Rgba([105, 95, 105, 0]);
        }
        let expect = 10.0 * (255.0f64 * 255.0 / 25.0).log10();
        assert!((psnr(&a, &b).unwrap() - expect).abs() < 1e-9);
        let mut c = a.clone();
        for (i, p) in c.pixels_mut().enumerate() {
            *p = image::Rgba([if i % 2 == 0 { 0 } else { 255 }; 4]);
        }
        let s = ssim(&a, &c).unwrap();
        assert!(s < 0.5, "{s}");
        assert!(psnr(&a, &RgbaImage::new(4, 8)).is_err());
    }
}
