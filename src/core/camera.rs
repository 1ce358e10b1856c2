//! The camera convention shared by the GPU path, the software ray caster and the VTK
//! comparison harness: perspective, vertical field of view, orbiting the centre of the
//! volume's bounds, view-up +y.

use glam::{Mat4, Vec3};

use super::error::{Error, Result};

/// Default vertical field of view in degrees.
pub const DEFAULT_FOVY_DEG: f32 = 30.0;

/// Orbit parameters: azimuth and elevation in degrees, distance in units of the bounds'
/// diagonal.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Orbit {
    pub azimuth_deg: f32,
    pub elevation_deg: f32,
    pub distance: f32,
}

impl Default for Orbit {
    fn default() -> Self {
        Orbit {
            azimuth_deg: 30.0,
            elevation_deg: 20.0,
            distance: 1.6,
        }
    }
}

/// Camera distances we accept, in bounds diagonals. Below the minimum the eye sits
/// on the focal point (a degenerate view: black images); above the maximum the f32
/// depth range loses the volume.
pub const DISTANCE_RANGE: (f32, f32) = (0.01, 1e4);

impl Orbit {
    /// Parses `AZ,EL,DIST` (DIST within [`DISTANCE_RANGE`]).
    pub fn parse(s: &str) -> Result<Self> {
        let parts: Vec<f32> = s
            .split(',')
            .map(|p| p.trim().parse::<f32>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| Error::invalid("camera", format!("`{s}` is not AZ,EL,DIST")))?;
        match parts[..] {
            [az, el, d]
                if az.is_finite()
                    && el.is_finite()
                    && (DISTANCE_RANGE.0..=DISTANCE_RANGE.1).contains(&d) =>
            {
                Ok(Orbit {
                    azimuth_deg: az,
                    elevation_deg: el,
                    distance: d,
                })
            }
            [_, _, d] if d.is_finite() && d > 0.0 => Err(Error::invalid(
                "camera",
                format!(
                    "`{s}`: distance {d:e} diagonals is a degenerate view (the eye on the focal \
                     point, or beyond the depth range); DIST must lie in {}..={}",
                    DISTANCE_RANGE.0, DISTANCE_RANGE.1
                ),
            )),
            _ => Err(Error::invalid(
                "camera",
                format!("`{s}`: expected three finite numbers AZ,EL,DIST with DIST > 0"),
            )),
        }
    }
}

/// A perspective camera in world coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub eye: Vec3,
    pub target: Vec3,
    pub up: Vec3,
    pub fovy_deg: f32,
    pub aspect: f32,
    pub near: f32,
    pub far: f32,
}

impl Camera {
    /// The orbit camera for bounds `[lo, hi]`: focal point at the centre `c`,
    /// `D = distance·|hi − lo|`, eye at `c + D·(cos el·sin az, sin el, cos el·cos az)`.
    pub fn orbit(bounds: ([f32; 3], [f32; 3]), orbit: Orbit, aspect: f32) -> Camera {
        let (lo, hi) = (Vec3::from(bounds.0), Vec3::from(bounds.1));
        let c = 0.5 * (lo + hi);
        let diag = (hi - lo).length().max(f32::MIN_POSITIVE);
        let d = orbit.distance * diag;
        let (az, el) = (
            orbit.azimuth_deg.to_radians(),
            orbit.elevation_deg.to_radians(),
        );
        let dir = Vec3::new(el.cos() * az.sin(), el.sin(), el.cos() * az.cos());
        let mut up = Vec3::Y;
        if dir.cross(up).length_squared() < 1e-8 {
            // Looking straight down or up: VTK keeps the last up; we pick −z.
            up = -Vec3::Z;
        }
        Camera {
            eye: c + d * dir,
            target: c,
            up,
            fovy_deg: DEFAULT_FOVY_DEG,
            aspect,
            near: (d - diag).max(1e-3 * diag),
            far: d + diag,
        }
    }

    /// Unit vector from the eye towards the focal point.
    pub fn view_dir(&self) -> Vec3 {
        (self.target - self.eye).normalize()
    }

    /// World → view (right-handed, looking down −z).
    pub fn view(&self) -> Mat4 {
        Mat4::look_at_rh(self.eye, self.target, self.up)
    }

    /// View → Vulkan clip space: depth 0..1 and y flipped, so that framebuffer row 0
    /// (the PNG's top row) shows the camera's up.
    pub fn projection_vulkan(&self) -> Mat4 {
        let mut p =
            Mat4::perspective_rh(self.fovy_deg.to_radians(), self.aspect, self.near, self.far);
        p.y_axis.y = -p.y_axis.y;
        p
    }

    /// World → Vulkan clip space.
    pub fn view_projection(&self) -> Mat4 {
        self.projection_vulkan() * self.view()
    }

    /// The ray through the centre of pixel `(px, py)` of a `width × height` image, row 0
    /// at the top: origin at the eye, unit direction.
    pub fn ray(&self, px: f32, py: f32, width: u32, height: u32) -> (Vec3, Vec3) {
        let f = self.view_dir();
        let r = f.cross(self.up).normalize();
        let u = r.cross(f);
        let t = (0.5 * self.fovy_deg.to_radians()).tan();
        let x = (2.0 * (px + 0.5) / width as f32 - 1.0) * t * self.aspect;
        let y = (1.0 - 2.0 * (py + 0.5) / height as f32) * t;
        (self.eye, (f + x * r + y * u).normalize())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orbit_convention() {
        let cam = Camera::orbit(
            ([0.0; 3], [2.0; 3]),
            Orbit {
                azimuth_deg: 90.0,
                elevation_deg: 0.0,
                distance: 1.0,
            },
            1.0,
        );
        let diag = 12f32.sqrt();
        assert!((cam.eye - Vec3::new(1.0 + diag, 1.0, 1.0)).length() < 1e-5);
        assert!(Orbit::parse("1,2").is_err());
        assert!(Orbit::parse("1,2,0").is_err());
        let e = Orbit::parse("30,20,1e-8").unwrap_err().to_string();
        assert!(e.contains("degenerate"), "{e}");
        assert!(Orbit::parse("30,-20,0.01").is_ok());
        assert_eq!(Orbit::parse("10, 20, 3").unwrap().distance, 3.0);
    }

    #[test]
    fn up_projects_to_top_row_and_rays_match_projection() {
        let cam = Camera::orbit(([0.0; 3], [1.0; 3]), Orbit::default(), 1.5);
        let vp = cam.view_projection();
        let above = vp.project_point3(cam.target + 0.1 * cam.up);
        assert!(
            above.y < 0.0,
            "up must map to negative NDC y (top row in Vulkan)"
        );
        // The ray through a pixel projects back onto that pixel.
        let (w, h) = (300u32, 200u32);
        let (o, d) = cam.ray(40.0, 150.0, w, h);
        let p = vp.project_point3(o + 2.0 * d);
        let px = (p.x + 1.0) * 0.5 * w as f32 - 0.5;
        let py = (p.y + 1.0) * 0.5 * h as f32 - 0.5;
        assert!(
            (px - 40.0).abs() < 1e-2 && (py - 150.0).abs() < 1e-2,
            "{px} {py}"
        );
    }
}
