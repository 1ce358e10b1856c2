//! The camera convention shared by the GPU path, the software ray caster and the VTK
//! comparison harness: perspective, vertical field of view, orbiting the centre of the
//! volume's bounds, view-up +y. A [`ViewFrame`] turns the convention to another up
//! (`--view-up`) or an anatomical view (`--view anterior`, [`crate::core::anatomy`]):
//! the orbit is then taken in that frame.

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

/// Where the orbit convention's axes point in world space: `up` plays +y (the view-up,
/// and the axis the azimuth turns about), `front` plays +z (where azimuth 0, elevation
/// 0 puts the eye). Orthonormal. The default is +y, +z: the plain convention.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewFrame {
    pub up: Vec3,
    pub front: Vec3,
}

impl Default for ViewFrame {
    fn default() -> Self {
        ViewFrame {
            up: Vec3::Y,
            front: Vec3::Z,
        }
    }
}

impl ViewFrame {
    /// The frame with view-up `up` (any length > 0): the smallest rotation that takes
    /// +y to `up` applied to the convention, so +y gives the default frame.
    pub fn from_up(up: Vec3) -> Result<Self> {
        let u = up.normalize_or_zero();
        if !u.is_finite() || u == Vec3::ZERO {
            return Err(Error::invalid(
                "view up",
                format!("{up}: must be a finite, non-zero vector"),
            ));
        }
        if u == Vec3::Y {
            return Ok(ViewFrame::default());
        }
        let r = glam::Quat::from_rotation_arc(Vec3::Y, u);
        Ok(ViewFrame {
            up: u,
            front: (r * Vec3::Z).normalize(),
        })
    }

    /// The frame whose eye direction (azimuth 0, elevation 0) is `front` and whose up
    /// is `up`; both unit and orthogonal.
    pub fn new(front: Vec3, up: Vec3) -> Result<Self> {
        let (f, u) = (front.normalize_or_zero(), up.normalize_or_zero());
        if f == Vec3::ZERO || u == Vec3::ZERO || f.dot(u).abs() > 1e-6 {
            return Err(Error::invalid(
                "view frame",
                format!("front {front} and up {up} must be non-zero and orthogonal"),
            ));
        }
        Ok(ViewFrame { up: u, front: f })
    }

    /// The frame's third axis (+x of the convention): `up × front`.
    pub fn right(&self) -> Vec3 {
        self.up.cross(self.front)
    }

    /// `v` given in the convention's axes, in world axes. Exact for the default frame
    /// (the products with 0 and 1 and the sums with 0 are exact).
    pub fn to_world(&self, v: Vec3) -> Vec3 {
        self.right() * v.x + self.up * v.y + self.front * v.z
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
        Camera::orbit_in(bounds, orbit, ViewFrame::default(), aspect)
    }

    /// [`Camera::orbit`] in `frame`: the direction and the up are the convention's,
    /// turned into the frame's axes ([`ViewFrame::to_world`]).
    pub fn orbit_in(
        bounds: ([f32; 3], [f32; 3]),
        orbit: Orbit,
        frame: ViewFrame,
        aspect: f32,
    ) -> Camera {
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
        let (dir, up) = (frame.to_world(dir), frame.to_world(up));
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
    fn view_frames_turn_the_convention() {
        let b = ([0.0; 3], [2.0, 4.0, 6.0]);
        let o = Orbit::default();
        assert_eq!(
            Camera::orbit_in(b, o, ViewFrame::from_up(Vec3::Y).unwrap(), 1.0),
            Camera::orbit(b, o, 1.0)
        );
        // Up +z: the eye at azimuth 0, elevation 0 lies along the frame's front, the
        // camera's up is +z, and the azimuth turns about +z.
        let f = ViewFrame::from_up(Vec3::new(0.0, 0.0, 3.0)).unwrap();
        let flat = Orbit {
            azimuth_deg: 0.0,
            elevation_deg: 0.0,
            distance: 1.0,
        };
        let c = Camera::orbit_in(b, flat, f, 1.0);
        assert_eq!(c.up, Vec3::Z);
        assert!((-c.view_dir() - f.front).length() < 1e-6);
        assert!(f.front.dot(Vec3::Z).abs() < 1e-6);
        let turned = Camera::orbit_in(
            b,
            Orbit {
                azimuth_deg: 90.0,
                ..flat
            },
            f,
            1.0,
        );
        assert!(
            (turned.eye.z - c.eye.z).abs() < 1e-4,
            "azimuth keeps the height"
        );
        assert!(ViewFrame::from_up(Vec3::ZERO).is_err());
        // Upside down: still an orthonormal frame.
        let down = ViewFrame::from_up(-Vec3::Y).unwrap();
        assert_eq!(down.up, -Vec3::Y);
        assert!(down.front.dot(down.up).abs() < 1e-6 && (down.front.length() - 1.0).abs() < 1e-6);
        assert!(ViewFrame::new(Vec3::Y, Vec3::Y).is_err());
        // An anterior view of RAS data: front +y (anterior), up +z (superior).
        let a = ViewFrame::new(Vec3::Y, Vec3::Z).unwrap();
        let c = Camera::orbit_in(b, flat, a, 1.0);
        assert!((c.eye - (c.target + c.eye.distance(c.target) * Vec3::Y)).length() < 1e-4);
        assert_eq!(a.right(), -Vec3::X, "the subject's left shows on the right");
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
