//! The software ray caster (SPEC §9, seed 4.3): the reference image for the GPU path and
//! the error-controlled adaptive integration the seed measures in its Table 4.1.
//!
//! # Model
//!
//! Emission–absorption, with the same colormap semantics as the GPU slice renderer. The
//! colormap gives straight RGBA with opacity `α(v)` per reference distance `d0`
//! ([`TransferFunction::unit_distance`](crate::core::TransferFunction::unit_distance)); the GPU composites slices at spacing `Δ` with
//! `α' = 1 − (1 − α)^(Δ/d0)` and premultiplied colour `c·α'`. Per unit length that is
//!
//! ```text
//! κ(v) = −ln(1 − α(v)) / d0          (α clamped to ≤ 1 − 10⁻⁶)
//! q(v) = rgb(v) · κ(v)
//! ```
//!
//! so that a homogeneous layer of thickness `Δ` gives exactly `c·α'` and transparency
//! `1 − α'`, as the compositing does. Along a ray (parameter `s` in world units, front to
//! back) the pixel is
//!
//! ```text
//! C = ∫ q(s) · exp(−∫₀ˢ κ) ds,    T = exp(−∫ κ),    pixel = C + T · background
//! ```
//!
//! Each evaluation of the integrand is one trilinear interpolation of the volume plus
//! one colormap lookup; both modes count them exactly.
//!
//! # Modes
//!
//! * [`Mode::Standard`]: uniform steps, the trapezoid rule, early ray termination
//!   ([`integrate::standard`]).
//! * [`Mode::Adaptive`]: the seed's error-controlled bisection with trapezoid/Simpson
//!   local errors weighted by the transparency in front ([`integrate::adaptive`]).
//!
//! Empty-space skipping ([`skip::Occupancy`], built from bricks) restricts both to the
//! spans of the ray inside occupied blocks.

pub mod field;
pub mod integrate;
pub mod render;
pub mod skip;

pub use integrate::{AdaptiveParams, Integral, Sample, StandardParams, Workspace};
pub use render::{
    Image, Mode, RenderOptions, RenderStats, Rendered, Scene, reference_image,
    reference_image_blend, reference_image_channels,
};
pub use skip::Occupancy;

#[cfg(test)]
mod tests;
