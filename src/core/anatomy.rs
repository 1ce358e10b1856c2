//! Named anatomical spaces (which body direction each world axis points to) and the
//! standard views of `--view anterior|posterior|left|right|superior|inferior`.
//!
//! Where a volume's space comes from: NIfTI with an sform or qform is RAS+ by
//! definition (`nifti1.h`); NRRD names it in `space` (`right-anterior-superior` / `RAS`,
//! `left-anterior-superior` / `LAS`, `left-posterior-superior` / `LPS`); MetaImage files
//! are written by ITK, whose world is LPS+, and `AnatomicalOrientation` (a three-letter
//! code such as `RAI`) marks a file as anatomical. A volume without any of these has no
//! named space and `--view` is refused for it.

use glam::Vec3;

use super::camera::ViewFrame;
use super::error::{Error, Result};

/// A body direction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Right,
    Left,
    Anterior,
    Posterior,
    Superior,
    Inferior,
}

impl Side {
    /// The opposite direction.
    pub fn opposite(self) -> Side {
        match self {
            Side::Right => Side::Left,
            Side::Left => Side::Right,
            Side::Anterior => Side::Posterior,
            Side::Posterior => Side::Anterior,
            Side::Superior => Side::Inferior,
            Side::Inferior => Side::Superior,
        }
    }

    /// The first letter (`R`, `L`, `A`, `P`, `S`, `I`).
    pub fn letter(self) -> char {
        match self {
            Side::Right => 'R',
            Side::Left => 'L',
            Side::Anterior => 'A',
            Side::Posterior => 'P',
            Side::Superior => 'S',
            Side::Inferior => 'I',
        }
    }

    fn axis(self) -> usize {
        match self {
            Side::Right | Side::Left => 0,
            Side::Anterior | Side::Posterior => 1,
            Side::Superior | Side::Inferior => 2,
        }
    }

    /// Parses a `--view` name: `anterior`, `posterior`, `left`, `right`, `superior`,
    /// `inferior`.
    pub fn parse_view(s: &str) -> Result<Side> {
        Ok(match s.trim().to_ascii_lowercase().as_str() {
            "anterior" => Side::Anterior,
            "posterior" => Side::Posterior,
            "left" => Side::Left,
            "right" => Side::Right,
            "superior" => Side::Superior,
            "inferior" => Side::Inferior,
            other => {
                return Err(Error::invalid(
                    "view",
                    format!(
                        "`{other}` is not one of anterior, posterior, left, right, superior, \
                         inferior"
                    ),
                ));
            }
        })
    }
}

/// An anatomical space: the body direction each of the world's +x, +y, +z points to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct AnatomicalSpace {
    pub axes: [Side; 3],
}

impl AnatomicalSpace {
    /// +x right, +y anterior, +z superior (NIfTI, MNI).
    pub const RAS: AnatomicalSpace = AnatomicalSpace {
        axes: [Side::Right, Side::Anterior, Side::Superior],
    };
    /// +x left, +y posterior, +z superior (DICOM, ITK).
    pub const LPS: AnatomicalSpace = AnatomicalSpace {
        axes: [Side::Left, Side::Posterior, Side::Superior],
    };
    /// +x left, +y anterior, +z superior.
    pub const LAS: AnatomicalSpace = AnatomicalSpace {
        axes: [Side::Left, Side::Anterior, Side::Superior],
    };

    /// The space of an NRRD `space` field, or `None` for the non-anatomical ones
    /// (`scanner-xyz`, `3D-right-handed`, …) and unknown names. The `-time` variants
    /// are 4-D and not read here.
    pub fn from_nrrd(s: &str) -> Option<AnatomicalSpace> {
        match s.trim().to_ascii_lowercase().as_str() {
            "right-anterior-superior" | "ras" => Some(Self::RAS),
            "left-anterior-superior" | "las" => Some(Self::LAS),
            "left-posterior-superior" | "lps" => Some(Self::LPS),
            _ => None,
        }
    }

    /// The NRRD name of the space (`right-anterior-superior`, …).
    pub fn nrrd_name(&self) -> String {
        self.axes
            .map(|s| format!("{s:?}").to_ascii_lowercase())
            .join("-")
    }

    /// The three letters, e.g. `RAS`.
    pub fn code(&self) -> String {
        self.axes.iter().map(|s| s.letter()).collect()
    }

    /// The unit world vector pointing towards `side`.
    pub fn direction(&self, side: Side) -> Vec3 {
        let a = side.axis();
        let mut v = Vec3::ZERO;
        v[a] = if self.axes[a] == side { 1.0 } else { -1.0 };
        v
    }

    /// The matrix taking world coordinates in this space to coordinates in `other`
    /// (a signed permutation: RAS → LPS negates x and y).
    pub fn to(&self, other: &AnatomicalSpace) -> glam::DMat4 {
        let mut m = glam::DMat4::IDENTITY;
        for (a, &want) in other.axes.iter().enumerate() {
            let mut row = glam::DVec4::ZERO;
            for (b, &have) in self.axes.iter().enumerate() {
                if have.axis() == want.axis() {
                    row[b] = if have == want { 1.0 } else { -1.0 };
                }
            }
            m.x_axis[a] = row.x;
            m.y_axis[a] = row.y;
            m.z_axis[a] = row.z;
        }
        m
    }

    /// ITK's orientation code of a grid whose index axes have the world directions
    /// `columns` in this space: per axis, the side it comes *from* (ITK's identity in
    /// LPS is `RAI`), by the largest component.
    pub fn itk_code(&self, columns: [glam::DVec3; 3]) -> String {
        columns
            .iter()
            .map(|c| {
                let a = c.abs().max_position();
                let toward = if c[a] > 0.0 {
                    self.axes[a]
                } else {
                    self.axes[a].opposite()
                };
                toward.opposite().letter()
            })
            .collect()
    }

    /// The view from `side`: the eye on that side of the volume looking across it; up
    /// is superior, except for the superior and inferior views, whose up is anterior.
    pub fn view(&self, side: Side) -> ViewFrame {
        let up = match side {
            Side::Superior | Side::Inferior => Side::Anterior,
            _ => Side::Superior,
        };
        ViewFrame {
            up: self.direction(up),
            front: self.direction(side),
        }
    }
}

/// Whether a MetaImage `AnatomicalOrientation` value is a valid three-letter code (one
/// letter of each pair R/L, A/P, S/I).
pub fn is_orientation_code(s: &str) -> bool {
    let s = s.trim().to_ascii_uppercase();
    let pairs = [['R', 'L'], ['A', 'P'], ['S', 'I']];
    s.len() == 3
        && pairs
            .iter()
            .all(|p| s.chars().filter(|c| p.contains(c)).count() == 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spaces_names_and_views() {
        assert_eq!(
            AnatomicalSpace::from_nrrd("right-anterior-superior"),
            Some(AnatomicalSpace::RAS)
        );
        assert_eq!(
            AnatomicalSpace::from_nrrd("LPS"),
            Some(AnatomicalSpace::LPS)
        );
        assert_eq!(AnatomicalSpace::from_nrrd("scanner-xyz"), None);
        assert_eq!(AnatomicalSpace::LPS.nrrd_name(), "left-posterior-superior");
        assert_eq!(AnatomicalSpace::LAS.code(), "LAS");
        let ras = AnatomicalSpace::RAS;
        assert_eq!(ras.direction(Side::Anterior), Vec3::Y);
        assert_eq!(ras.direction(Side::Left), -Vec3::X);
        assert_eq!(AnatomicalSpace::LPS.direction(Side::Anterior), -Vec3::Y);
        let a = ras.view(Side::Anterior);
        assert_eq!((a.front, a.up), (Vec3::Y, Vec3::Z));
        let s = ras.view(Side::Superior);
        assert_eq!((s.front, s.up), (Vec3::Z, Vec3::Y));
        for side in [Side::Left, Side::Posterior, Side::Inferior, Side::Right] {
            let f = ras.view(side);
            assert_eq!(f.front.dot(f.up), 0.0);
            assert_eq!(Side::parse_view(&format!("{side:?}")).unwrap(), side);
            assert_eq!(side.opposite().opposite(), side);
        }
        assert!(Side::parse_view("front").is_err());
        let m = ras.to(&AnatomicalSpace::LPS);
        assert_eq!(
            m.transform_point3(glam::DVec3::new(1.0, 2.0, 3.0)),
            glam::DVec3::new(-1.0, -2.0, 3.0)
        );
        assert_eq!(
            AnatomicalSpace::LPS.to(&AnatomicalSpace::LPS),
            glam::DMat4::IDENTITY
        );
        let id = [glam::DVec3::X, glam::DVec3::Y, glam::DVec3::Z];
        assert_eq!(AnatomicalSpace::LPS.itk_code(id), "RAI");
        assert_eq!(AnatomicalSpace::LPS.itk_code(id.map(|c| -c)), "LPS");
        assert!(is_orientation_code("RAI") && is_orientation_code("lps"));
        assert!(!is_orientation_code("RRS") && !is_orientation_code("??"));
    }
}
