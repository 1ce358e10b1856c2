//! Atlas residency: the atlas images, each with its own layout/access state, and the
//! placement table — the single source of truth for which brick lies where and whether
//! its texels are on the device.
//!
//! A brick in the table is in one of three states: *resident* (its copy completed on the
//! device), *in flight* (its last copy is recorded in a submission tagged with a
//! timeline value not reached yet) or *pending* (queued in the uploader). A new brick set
//! goes through [`pack::repack`] against the table, so bricks that survive a colormap
//! change keep their place and their state: a resident survivor stays resident, an
//! in-flight one stays in flight, a pending one is queued again — no work is lost when
//! a newer change arrives before the uploads of the previous one finish.
//!
//! **Drawing rule**: a brick is drawable iff it is resident for the current placement
//! ([`AtlasResidency::drawable`]). During a change the renderer draws the survivors plus
//! the new bricks finished so far; vanished bricks are never drawn after the change,
//! because their atlas space may already be reused by the new set's copies.

use std::sync::Arc;

use ash::vk;

use super::barrier::ImageState;
use super::context::Context;
use super::error::{Error, Result};
use super::image::{Image, ImageDesc};
use super::release::{DeferredRelease, Garbage};
use super::stream::BrickCopy;
use crate::core::pack::{self, PackOptions};
use crate::core::{AtlasLayout, Brick, Volume, VoxelType};

/// Occupancy below which a colormap change packs afresh instead of filling holes.
pub const REPACK_MIN_OCCUPANCY: f64 = 0.3;

/// What a brick-set change did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LayoutChange {
    /// Bricks queued for upload.
    pub bricks_queued: usize,
    /// Bricks that kept their place and are not uploaded again.
    pub bricks_kept: usize,
    /// True when the atlas images were (re)created.
    pub atlases_recreated: bool,
}

/// One atlas image and what it was last used for.
pub struct Atlas {
    pub image: Image,
    pub state: ImageState,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum BrickState {
    Pending,
    /// Last copy recorded in the submission with this timeline value.
    InFlight(u64),
    Resident,
}

/// Atlas images plus the placement table.
pub struct AtlasResidency {
    atlases: Vec<Atlas>,
    format: vk::Format,
    volume: Option<Arc<Volume>>,
    bricks: Vec<Brick>,
    layout: AtlasLayout,
    state: Vec<BrickState>,
    drawable: Vec<bool>,
    /// Components per texel: 1, or 2 / 4 for a stack of channels
    /// ([`crate::core::channels::atlas_components`]).
    components: u32,
}

/// What atlases are used for: sampled, uploaded into, read back by tools.
const ATLAS_USAGE: vk::ImageUsageFlags = vk::ImageUsageFlags::from_raw(
    vk::ImageUsageFlags::SAMPLED.as_raw()
        | vk::ImageUsageFlags::TRANSFER_DST.as_raw()
        | vk::ImageUsageFlags::TRANSFER_SRC.as_raw(),
);

/// Refuses an atlas larger than the device's `maxResourceSize` for its format, with an
/// error naming it (instead of an invalid `vkCreateImage`).
fn check_resource_size(ctx: &Context, format: vk::Format, i: usize, e: [u32; 3]) -> Result<()> {
    // SAFETY: plain query on our physical device.
    let props = unsafe {
        ctx.instance().get_physical_device_image_format_properties(
            ctx.physical_device(),
            format,
            vk::ImageType::TYPE_3D,
            vk::ImageTiling::OPTIMAL,
            ATLAS_USAGE,
            vk::ImageCreateFlags::empty(),
        )
    }
    .map_err(|r| Error::from_vk("vkGetPhysicalDeviceImageFormatProperties", r))?;
    let texel = format_bytes(format);
    let bytes = e.iter().map(|&n| n as u64).product::<u64>() * texel;
    if bytes > props.max_resource_size {
        return Err(Error::Unsupported(format!(
            "atlas {i} ({}x{}x{}, {bytes} bytes) exceeds the device's maxResourceSize {}",
            e[0], e[1], e[2], props.max_resource_size
        )));
    }
    Ok(())
}

/// The atlas texel format of a voxel type.
pub fn atlas_format(t: VoxelType) -> vk::Format {
    atlas_format_of(t, 1)
}

/// The atlas texel format of a voxel type with `components` (1, 2 or 4) channels.
pub fn atlas_format_of(t: VoxelType, components: u32) -> vk::Format {
    match (t, components) {
        (VoxelType::U8, 1) => vk::Format::R8_UNORM,
        (VoxelType::U8, 2) => vk::Format::R8G8_UNORM,
        (VoxelType::U8, _) => vk::Format::R8G8B8A8_UNORM,
        (_, 1) => vk::Format::R16_UNORM,
        (_, 2) => vk::Format::R16G16_UNORM,
        (_, _) => vk::Format::R16G16B16A16_UNORM,
    }
}

/// Bytes per texel of an atlas format.
fn format_bytes(format: vk::Format) -> u64 {
    match format {
        vk::Format::R8_UNORM => 1,
        vk::Format::R8G8_UNORM | vk::Format::R16_UNORM => 2,
        vk::Format::R8G8B8A8_UNORM | vk::Format::R16G16_UNORM => 4,
        _ => 8,
    }
}

impl Default for AtlasResidency {
    fn default() -> Self {
        AtlasResidency {
            atlases: Vec::new(),
            format: vk::Format::UNDEFINED,
            volume: None,
            bricks: Vec::new(),
            layout: AtlasLayout::default(),
            state: Vec::new(),
            drawable: Vec::new(),
            components: 1,
        }
    }
}

impl AtlasResidency {
    /// Sets the components per texel for the next brick set (1 for one channel,
    /// [`crate::core::channels::atlas_components`] for a stack); a change recreates
    /// the atlases.
    pub fn set_components(&mut self, components: u32) {
        self.components = components;
    }

    /// Bytes per texel of the current component count for `volume`'s type.
    pub fn texel_bytes(&self, volume: &Volume) -> u32 {
        volume.voxel_type().texel_size() as u32 * self.components
    }

    /// The atlases in layout order.
    pub fn atlases(&self) -> &[Atlas] {
        &self.atlases
    }

    /// The current bricks (in the order the caller gave them).
    pub fn bricks(&self) -> &[Brick] {
        &self.bricks
    }

    /// The current placements.
    pub fn layout(&self) -> &AtlasLayout {
        &self.layout
    }

    /// The current volume.
    pub fn volume(&self) -> Option<&Arc<Volume>> {
        self.volume.as_ref()
    }

    /// Per brick: true when its texels are on the device for its current place.
    pub fn drawable(&self) -> &[bool] {
        &self.drawable
    }

    /// True when every brick is resident.
    pub fn complete(&self) -> bool {
        self.state.iter().all(|s| *s == BrickState::Resident)
    }

    /// Bricks not resident yet.
    pub fn missing(&self) -> usize {
        self.state
            .iter()
            .filter(|s| **s != BrickState::Resident)
            .count()
    }

    /// The atlases, mutable (the uploader updates their states).
    pub fn atlases_mut(&mut self) -> &mut [Atlas] {
        &mut self.atlases
    }

    /// Marks the bricks a recorded chunk finished as in flight under `tag`.
    pub fn recorded(&mut self, finished: &[u32], tag: u64) {
        for &b in finished {
            if let Some(s) = self.state.get_mut(b as usize)
                && *s == BrickState::Pending
            {
                *s = BrickState::InFlight(tag);
            }
        }
    }

    /// Promotes in-flight bricks whose submission the timeline passed.
    pub fn completed(&mut self, completed: u64) {
        for (s, d) in self.state.iter_mut().zip(&mut self.drawable) {
            if let BrickState::InFlight(t) = *s
                && t <= completed
            {
                *s = BrickState::Resident;
                *d = true;
            }
        }
    }

    /// Validates `layout` for `bricks` of `volume` against the device limits.
    fn check(
        &self,
        ctx: &Context,
        volume: &Volume,
        bricks: &[Brick],
        layout: &AtlasLayout,
    ) -> Result<()> {
        let texel = self.texel_bytes(volume);
        if layout.texel_bytes != texel {
            return Err(Error::invalid(
                "atlas layout",
                format!(
                    "{} bytes per texel, but {} volumes need {texel}",
                    layout.texel_bytes,
                    volume.voxel_type()
                ),
            ));
        }
        if layout.placements.len() != bricks.len() {
            return Err(Error::invalid(
                "atlas layout",
                format!(
                    "{} placements for {} bricks",
                    layout.placements.len(),
                    bricks.len()
                ),
            ));
        }
        let max3d = ctx.properties().limits.max_image_dimension3_d;
        let dims = volume.dims();
        for (i, (b, p)) in bricks.iter().zip(&layout.placements).enumerate() {
            let e = layout.atlases.get(p.atlas as usize).ok_or_else(|| {
                Error::invalid("atlas layout", format!("brick {i}: no atlas {}", p.atlas))
            })?;
            let s = layout.box_size(b);
            if (0..3).any(|a| p.offset[a] + s[a] > e[a])
                || (0..3).any(|a| b.cells.hi[a] as usize >= dims[a] || b.cells.is_empty())
            {
                return Err(Error::invalid(
                    "atlas layout",
                    format!(
                        "brick {i} ({:?}) does not fit its atlas or the volume",
                        b.cells
                    ),
                ));
            }
        }
        if let Some(e) = layout.atlases.iter().find(|e| e.iter().any(|&n| n > max3d)) {
            return Err(Error::Unsupported(format!(
                "atlas {e:?} exceeds maxImageDimension3D {max3d}"
            )));
        }
        Ok(())
    }

    /// A new brick set, placed by [`pack::repack`] against the current table.
    pub fn repack(
        &mut self,
        ctx: &Context,
        release: &mut DeferredRelease,
        release_after: u64,
        volume: Arc<Volume>,
        bricks: &[Brick],
        opts: PackOptions,
    ) -> Result<(LayoutChange, Vec<BrickCopy>)> {
        let same_volume = self
            .volume
            .as_ref()
            .is_some_and(|v| Arc::ptr_eq(v, &volume));
        let mut opts = opts;
        opts.texel_bytes = self.texel_bytes(&volume);
        let layout = if same_volume {
            pack::repack(
                &self.bricks,
                &self.layout,
                bricks,
                opts,
                REPACK_MIN_OCCUPANCY,
            )?
            .layout
        } else {
            pack::pack(bricks, opts)?
        };
        self.set_layout(ctx, release, release_after, volume, bricks, &layout)
    }

    /// A new brick set with an explicit layout. Bricks with the same cells at the same
    /// place in atlases that keep their extents keep their state; the rest is queued.
    /// Returns the change and the full list of copies the uploader must hold now.
    pub fn set_layout(
        &mut self,
        ctx: &Context,
        release: &mut DeferredRelease,
        release_after: u64,
        volume: Arc<Volume>,
        bricks: &[Brick],
        layout: &AtlasLayout,
    ) -> Result<(LayoutChange, Vec<BrickCopy>)> {
        self.check(ctx, &volume, bricks, layout)?;
        let format = atlas_format_of(volume.voxel_type(), self.components);
        let same_volume = self
            .volume
            .as_ref()
            .is_some_and(|v| Arc::ptr_eq(v, &volume));
        let same_atlases = same_volume
            && format == self.format
            && self.atlases.len() == layout.atlases.len()
            && self.atlases.iter().zip(&layout.atlases).all(|(a, e)| {
                let x = a.image.extent;
                [x.width, x.height, x.depth] == *e
            });
        let mut change = LayoutChange::default();
        let mut old_state: std::collections::HashMap<_, BrickState> = Default::default();
        if same_atlases {
            for ((b, p), s) in self
                .bricks
                .iter()
                .zip(&self.layout.placements)
                .zip(&self.state)
            {
                old_state.insert((b.cells, p.atlas, p.offset), *s);
            }
        } else {
            // New images first: on failure the table and the old images stay as they were.
            let mut made = Vec::with_capacity(layout.atlases.len());
            for (i, e) in layout.atlases.iter().enumerate() {
                let image = check_resource_size(ctx, format, i, *e).and_then(|()| {
                    Image::create(
                        ctx,
                        &ImageDesc {
                            name: &format!("atlas {i}"),
                            image_type: vk::ImageType::TYPE_3D,
                            format,
                            extent: vk::Extent3D {
                                width: e[0],
                                height: e[1],
                                depth: e[2],
                            },
                            usage: ATLAS_USAGE,
                        },
                    )
                });
                match image {
                    Ok(image) => made.push(Atlas {
                        image,
                        state: ImageState::Undefined,
                    }),
                    Err(e) => {
                        for a in made {
                            a.image.destroy(ctx);
                        }
                        return Err(e);
                    }
                }
            }
            for old in std::mem::replace(&mut self.atlases, made) {
                release.push(release_after, Garbage::Image(old.image));
            }
            self.format = format;
            change.atlases_recreated = true;
        }
        let mut copies = Vec::new();
        let mut state = Vec::with_capacity(bricks.len());
        for (i, (b, p)) in bricks.iter().zip(&layout.placements).enumerate() {
            let s = match old_state.get(&(b.cells, p.atlas, p.offset)) {
                Some(BrickState::Resident) => BrickState::Resident,
                Some(&BrickState::InFlight(t)) => BrickState::InFlight(t),
                _ => BrickState::Pending,
            };
            if s == BrickState::Pending {
                copies.push(BrickCopy {
                    brick: i as u32,
                    sample_lo: b.cells.lo,
                    size: layout.box_size(b),
                    margin: layout.margin,
                    atlas: p.atlas,
                    offset: p.offset,
                });
            } else {
                change.bricks_kept += 1;
            }
            state.push(s);
        }
        change.bricks_queued = copies.len();
        self.drawable = state.iter().map(|s| *s == BrickState::Resident).collect();
        self.state = state;
        self.bricks = bricks.to_vec();
        self.layout = layout.clone();
        self.volume = Some(volume);
        Ok((change, copies))
    }

    /// Destroys the images. The GPU must be done with them.
    pub fn destroy(self, ctx: &Context) {
        for a in self.atlases {
            a.image.destroy(ctx);
        }
    }
}
