//! Images: an [`ImageDesc`], the [`Image`] holding handle, view and allocation, one
//! create function, explicit [`Image::destroy`]. Optimal tiling, device local.

use ash::vk;
use gpu_allocator::MemoryLocation;
use gpu_allocator::vulkan::Allocation;

use super::context::Context;
use super::error::{Error, Result, VkResultExt};
use super::memory;

/// What image to create.
#[derive(Clone, Debug)]
pub struct ImageDesc<'a> {
    pub name: &'a str,
    pub image_type: vk::ImageType,
    pub format: vk::Format,
    pub extent: vk::Extent3D,
    pub usage: vk::ImageUsageFlags,
}

/// A device-local image with one mip level, one layer, and a colour view.
#[derive(Debug)]
pub struct Image {
    pub raw: vk::Image,
    pub view: vk::ImageView,
    pub format: vk::Format,
    pub extent: vk::Extent3D,
    allocation: Option<Allocation>,
}

/// The colour subresource range of our images (one level, one layer).
pub const COLOR_RANGE: vk::ImageSubresourceRange = vk::ImageSubresourceRange {
    aspect_mask: vk::ImageAspectFlags::COLOR,
    base_mip_level: 0,
    level_count: 1,
    base_array_layer: 0,
    layer_count: 1,
};

/// The colour subresource layers for copies.
pub const COLOR_LAYERS: vk::ImageSubresourceLayers = vk::ImageSubresourceLayers {
    aspect_mask: vk::ImageAspectFlags::COLOR,
    mip_level: 0,
    base_array_layer: 0,
    layer_count: 1,
};

impl Image {
    /// Creates the image, allocates and binds its memory, and creates its view; a
    /// failure undoes what was made.
    pub fn create(ctx: &Context, desc: &ImageDesc<'_>) -> Result<Image> {
        let e = desc.extent;
        if e.width == 0 || e.height == 0 || e.depth == 0 {
            return Err(Error::invalid(desc.name, "image extent has a zero side"));
        }
        let info = vk::ImageCreateInfo::default()
            .image_type(desc.image_type)
            .format(desc.format)
            .extent(desc.extent)
            .mip_levels(1)
            .array_layers(1)
            .samples(vk::SampleCountFlags::TYPE_1)
            .tiling(vk::ImageTiling::OPTIMAL)
            .usage(desc.usage)
            .sharing_mode(vk::SharingMode::EXCLUSIVE)
            .initial_layout(vk::ImageLayout::UNDEFINED);
        // SAFETY: valid device and create info.
        let raw = unsafe { ctx.device().create_image(&info, None) }.vk("vkCreateImage")?;
        // SAFETY: `raw` was just created on this device.
        let requirements = unsafe { ctx.device().get_image_memory_requirements(raw) };
        let allocation =
            match memory::allocate(ctx, desc.name, requirements, MemoryLocation::GpuOnly, false) {
                Ok(a) => a,
                Err(e) => {
                    // SAFETY: unused, just created.
                    unsafe { ctx.device().destroy_image(raw, None) };
                    return Err(e);
                }
            };
        let undo = |allocation| {
            memory::free(ctx, allocation);
            // SAFETY: unused, just created.
            unsafe { ctx.device().destroy_image(raw, None) };
        };
        // SAFETY: the allocation satisfies `requirements` and is bound once.
        let bound = unsafe {
            ctx.device()
                .bind_image_memory(raw, allocation.memory(), allocation.offset())
        }
        .vk("vkBindImageMemory");
        if let Err(e) = bound {
            undo(allocation);
            return Err(e);
        }
        let view_type = match desc.image_type {
            vk::ImageType::TYPE_1D => vk::ImageViewType::TYPE_1D,
            vk::ImageType::TYPE_3D => vk::ImageViewType::TYPE_3D,
            _ => vk::ImageViewType::TYPE_2D,
        };
        let view_info = vk::ImageViewCreateInfo::default()
            .image(raw)
            .view_type(view_type)
            .format(desc.format)
            .subresource_range(COLOR_RANGE);
        // SAFETY: `raw` is bound to memory; the view matches its type and format.
        let view = match unsafe { ctx.device().create_image_view(&view_info, None) } {
            Ok(v) => v,
            Err(r) => {
                undo(allocation);
                return Err(Error::from_vk("vkCreateImageView", r));
            }
        };
        ctx.name(raw, desc.name);
        ctx.name(view, &format!("{} view", desc.name));
        Ok(Image {
            raw,
            view,
            format: desc.format,
            extent: desc.extent,
            allocation: Some(allocation),
        })
    }

    /// Destroys the view, frees the memory, then destroys the image. The GPU must be
    /// done with it.
    pub fn destroy(mut self, ctx: &Context) {
        // SAFETY: created by us on this device; the caller guarantees it is unused.
        unsafe { ctx.device().destroy_image_view(self.view, None) };
        if let Some(a) = self.allocation.take() {
            memory::free(ctx, a);
        }
        // SAFETY: as above; its memory was freed just before.
        unsafe { ctx.device().destroy_image(self.raw, None) };
    }
}

impl Drop for Image {
    /// Only warns: destruction needs the context, so it is explicit (`destroy`).
    fn drop(&mut self) {
        if let Some(a) = &self.allocation {
            eprintln!(
                "sparsevol: image {:?} dropped without destroy(); its memory ({} bytes) leaks",
                self.raw,
                a.size()
            );
        }
    }
}
