//! `AtlasLayout`: all brick textures packed into as few 3D atlases as fit the device.
//!
//! 3D next-fit-decreasing-height over several base extents (SPEC §5).

use super::brick::Brick;
use super::error::{Error, Result};

/// Inputs to packing.
#[derive(Clone, Copy, Debug)]
pub struct PackOptions {
    /// Largest atlas extent per axis (the device's `maxImageDimension3D`).
    pub max_extent: u32,
    /// Largest bytes of one atlas, if bounded.
    pub budget_bytes: Option<u64>,
    /// Round the atlas height up to a power of two.
    pub pow2: bool,
    /// Bytes per texel.
    pub texel_bytes: u32,
}

impl Default for PackOptions {
    fn default() -> Self {
        PackOptions {
            max_extent: 4096,
            budget_bytes: None,
            pow2: false,
            texel_bytes: 1,
        }
    }
}

/// Where one brick's samples lie.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Placement {
    /// Index into [`AtlasLayout::atlases`].
    pub atlas: u32,
    /// Texel offset of the brick's first sample.
    pub offset: [u32; 3],
}

/// The packed atlases and every brick's place in them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AtlasLayout {
    /// Extent (texels per axis) of each atlas.
    pub atlases: Vec<[u32; 3]>,
    /// One placement per brick, in brick order.
    pub placements: Vec<Placement>,
    /// Bytes per texel.
    pub texel_bytes: u32,
}
