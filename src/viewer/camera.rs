//! The viewer's camera state: an orbit in `--camera`'s convention (azimuth, elevation
//! in degrees, distance in bounds diagonals, around the centre of the volume's bounds)
//! plus a pan offset of the focal point, turned into a core [`Camera`] per frame. With
//! no pan the camera is exactly `Camera::orbit` of the same orbit, so a screenshot and
//! `sparsevol render --camera AZ,EL,DIST` see the same thing.
//!
//! Interaction level of detail: while the camera is being dragged the frame is cut with
//! a quarter of the slices (at least [`MIN_DRAG_SLICES`]); releasing the button restores
//! the full count (standard in volume viewers: opacity-corrected, so only finer detail
//! changes, not the overall brightness).

use glam::Vec3;

use crate::core::{Camera, Orbit, ViewFrame};

/// Fewest slices drawn while dragging.
pub const MIN_DRAG_SLICES: u32 = 64;

/// Degrees of orbit per pixel of drag.
const DEG_PER_PIXEL: f32 = 0.4;

/// Named views along the volume's axes: the camera sits on that side, looking back at
/// the centre.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AxisView {
    PlusX,
    MinusX,
    PlusY,
    MinusY,
    PlusZ,
    MinusZ,
}

impl AxisView {
    /// Every named view, with its label.
    pub const ALL: [(AxisView, &'static str); 6] = [
        (AxisView::PlusX, "+X"),
        (AxisView::MinusX, "-X"),
        (AxisView::PlusY, "+Y"),
        (AxisView::MinusY, "-Y"),
        (AxisView::PlusZ, "+Z"),
        (AxisView::MinusZ, "-Z"),
    ];

    /// Azimuth and elevation of the view.
    pub fn angles(self) -> (f32, f32) {
        match self {
            AxisView::PlusX => (90.0, 0.0),
            AxisView::MinusX => (-90.0, 0.0),
            AxisView::PlusY => (0.0, 90.0),
            AxisView::MinusY => (0.0, -90.0),
            AxisView::PlusZ => (0.0, 0.0),
            AxisView::MinusZ => (180.0, 0.0),
        }
    }
}

/// Orbit + pan, with the orbit to return to on reset.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewCamera {
    pub orbit: Orbit,
    /// Offset of the focal point from the bounds' centre, world units.
    pub pan: Vec3,
    home: Orbit,
    /// The orbit's frame (`--view`, `--view-up`); the default is the plain convention.
    pub frame: ViewFrame,
}

impl ViewCamera {
    /// Starts at `orbit` (also the reset view).
    pub fn new(orbit: Orbit) -> Self {
        ViewCamera {
            orbit,
            pan: Vec3::ZERO,
            home: orbit,
            frame: ViewFrame::default(),
        }
    }

    /// The same camera orbiting in `frame`.
    pub fn in_frame(mut self, frame: ViewFrame) -> Self {
        self.frame = frame;
        self
    }

    /// The core camera for `bounds` and a window of `aspect` = width / height.
    pub fn camera(&self, bounds: ([f32; 3], [f32; 3]), aspect: f32) -> Camera {
        let mut c = Camera::orbit_in(bounds, self.orbit, self.frame, aspect);
        c.eye += self.pan;
        c.target += self.pan;
        c
    }

    /// Orbits by a drag of `(dx, dy)` pixels: right turns the azimuth up, down lowers
    /// the eye... the volume follows the mouse. Elevation stays within ±89°.
    pub fn drag_orbit(&mut self, dx: f32, dy: f32) {
        self.orbit_by(-dx * DEG_PER_PIXEL, dy * DEG_PER_PIXEL);
    }

    /// Orbits by `daz`, `del` degrees (the script's `orbit`).
    pub fn orbit_by(&mut self, daz: f32, del: f32) {
        self.orbit.azimuth_deg = (self.orbit.azimuth_deg + daz).rem_euclid(360.0);
        self.orbit.elevation_deg = (self.orbit.elevation_deg + del).clamp(-89.0, 89.0);
    }

    /// Pans by a drag of `(dx, dy)` pixels in a window `height` pixels high: the focal
    /// point moves in the view plane so the volume follows the mouse.
    pub fn drag_pan(&mut self, dx: f32, dy: f32, height: f32, bounds: ([f32; 3], [f32; 3])) {
        let c = self.camera(bounds, 1.0);
        let f = c.view_dir();
        let right = f.cross(c.up).normalize_or_zero();
        let up = right.cross(f);
        let dist = (c.eye - c.target).length();
        let world_per_px = 2.0 * dist * (c.fovy_deg.to_radians() * 0.5).tan() / height.max(1.0);
        self.pan += (-dx * right + dy * up) * world_per_px;
    }

    /// Distance × `factor` (wheel, the script's `zoom`), kept within 0.05 .. 100.
    pub fn zoom(&mut self, factor: f32) {
        if factor.is_finite() && factor > 0.0 {
            self.orbit.distance = (self.orbit.distance * factor).clamp(0.05, 100.0);
        }
    }

    /// Back to the starting orbit, no pan.
    pub fn reset(&mut self) {
        *self = ViewCamera::new(self.home).in_frame(self.frame);
    }

    /// Looks along a named axis, keeping the distance; the pan is cleared.
    pub fn axis_view(&mut self, view: AxisView) {
        let (az, el) = view.angles();
        self.orbit.azimuth_deg = az;
        self.orbit.elevation_deg = el;
        self.pan = Vec3::ZERO;
    }
}

/// Slices to cut: the full count, or the interaction level of detail while dragging.
pub fn slices_for(full: u32, dragging: bool) -> u32 {
    if dragging {
        (full / 4).max(MIN_DRAG_SLICES).min(full)
    } else {
        full
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const B: ([f32; 3], [f32; 3]) = ([0.0; 3], [10.0, 20.0, 5.0]);

    #[test]
    fn unpanned_camera_is_the_cli_orbit() {
        let o = Orbit {
            azimuth_deg: 40.0,
            elevation_deg: -10.0,
            distance: 2.0,
        };
        let v = ViewCamera::new(o);
        assert_eq!(v.camera(B, 1.5), Camera::orbit(B, o, 1.5));
    }

    #[test]
    fn axis_views_put_the_eye_on_that_side() {
        let mut v = ViewCamera::new(Orbit::default());
        let c = Vec3::new(5.0, 10.0, 2.5);
        for (view, _) in AxisView::ALL {
            v.axis_view(view);
            let e = v.camera(B, 1.0).eye - c;
            let want = match view {
                AxisView::PlusX => Vec3::X,
                AxisView::MinusX => -Vec3::X,
                AxisView::PlusY => Vec3::Y,
                AxisView::MinusY => -Vec3::Y,
                AxisView::PlusZ => Vec3::Z,
                AxisView::MinusZ => -Vec3::Z,
            };
            assert!(e.normalize().dot(want) > 0.999, "{view:?}: eye offset {e}");
        }
    }

    #[test]
    fn pan_moves_eye_and_target_together_and_reset_restores() {
        let start = Orbit::default();
        let mut v = ViewCamera::new(start);
        let before = v.camera(B, 1.0);
        v.drag_pan(30.0, -12.0, 500.0, B);
        let after = v.camera(B, 1.0);
        let d = after.target - before.target;
        assert!(d.length() > 0.0);
        assert!((after.eye - before.eye - d).length() < 1e-4);
        // Pan stays in the view plane.
        assert!(d.dot(before.view_dir()).abs() < 1e-4);
        v.orbit_by(33.0, 500.0);
        assert_eq!(v.orbit.elevation_deg, 89.0);
        v.zoom(0.5);
        v.reset();
        assert_eq!(v, ViewCamera::new(start));
    }

    #[test]
    fn drag_level_of_detail() {
        assert_eq!(slices_for(1200, false), 1200);
        assert_eq!(slices_for(1200, true), 300);
        assert_eq!(slices_for(100, true), 64);
        assert_eq!(slices_for(10, true), 10);
    }
}
