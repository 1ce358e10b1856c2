//! The swapchain: created for the surface's current extent, recreated on resize and
//! when presentation reports `OUT_OF_DATE`/`SUBOPTIMAL`; zero-sized (minimised) windows
//! get no swapchain until they have a size again. One "render finished" semaphore per
//! image, because an image's semaphore may only be reused once that image is acquired
//! again.

use ash::vk;

use super::error::{Result, ViewerError, VkExt};
use super::host::Host;

/// `--present-mode`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum PresentMode {
    /// Vsync, always available.
    #[default]
    Fifo,
    /// Newest frame replaces the queued one (falls back to fifo).
    Mailbox,
    /// No vsync, may tear (falls back to fifo).
    Immediate,
}

impl PresentMode {
    /// Parses `fifo|mailbox|immediate`.
    pub fn parse(s: &str) -> Option<PresentMode> {
        match s {
            "fifo" => Some(PresentMode::Fifo),
            "mailbox" => Some(PresentMode::Mailbox),
            "immediate" => Some(PresentMode::Immediate),
            _ => None,
        }
    }

    fn vk(self) -> vk::PresentModeKHR {
        match self {
            PresentMode::Fifo => vk::PresentModeKHR::FIFO,
            PresentMode::Mailbox => vk::PresentModeKHR::MAILBOX,
            PresentMode::Immediate => vk::PresentModeKHR::IMMEDIATE,
        }
    }
}

/// A swapchain and its images.
pub struct Swapchain {
    pub loader: ash::khr::swapchain::Device,
    pub raw: vk::SwapchainKHR,
    pub format: vk::Format,
    pub extent: vk::Extent2D,
    pub images: Vec<vk::Image>,
    pub views: Vec<vk::ImageView>,
    /// Signalled by the frame that renders into image i, waited on by its present.
    pub render_done: Vec<vk::Semaphore>,
    /// The mode in use (the requested one, or fifo when the surface lacks it).
    pub present_mode: vk::PresentModeKHR,
}

/// The colour format of the swapchain (UNORM, so the window shows the bytes the PNG
/// holds; egui converts to sRGB itself).
pub fn pick_format(host: &Host) -> Result<vk::SurfaceFormatKHR> {
    // SAFETY: valid physical device and surface.
    let formats = unsafe {
        host.surface_loader
            .get_physical_device_surface_formats(host.physical_device, host.surface)
    }
    .vk("vkGetPhysicalDeviceSurfaceFormatsKHR")?;
    for want in [vk::Format::B8G8R8A8_UNORM, vk::Format::R8G8B8A8_UNORM] {
        if let Some(f) = formats.iter().find(|f| f.format == want) {
            return Ok(*f);
        }
    }
    formats
        .first()
        .copied()
        .ok_or_else(|| ViewerError::Unsupported("the surface offers no formats".into()))
}

impl Swapchain {
    /// Creates a swapchain of `format` for the window's size `want` (used when the
    /// surface leaves the extent to us), replacing `old` when given. `Ok(None)`: the
    /// window is minimised (zero extent).
    pub fn create(
        host: &Host,
        format: vk::SurfaceFormatKHR,
        want: (u32, u32),
        mode: PresentMode,
        old: Option<Swapchain>,
    ) -> Result<Option<Swapchain>> {
        let loader = ash::khr::swapchain::Device::new(&host.instance, &host.device);
        // SAFETY: valid physical device and surface.
        let caps = unsafe {
            host.surface_loader
                .get_physical_device_surface_capabilities(host.physical_device, host.surface)
        }
        .vk("vkGetPhysicalDeviceSurfaceCapabilitiesKHR")?;
        let extent = if caps.current_extent.width != u32::MAX {
            caps.current_extent
        } else {
            vk::Extent2D {
                width: want
                    .0
                    .clamp(caps.min_image_extent.width, caps.max_image_extent.width),
                height: want
                    .1
                    .clamp(caps.min_image_extent.height, caps.max_image_extent.height),
            }
        };
        let old_raw = old.as_ref().map_or(vk::SwapchainKHR::null(), |s| s.raw);
        if extent.width == 0 || extent.height == 0 {
            if let Some(o) = old {
                o.destroy(host);
            }
            return Ok(None);
        }
        let need = vk::ImageUsageFlags::COLOR_ATTACHMENT | vk::ImageUsageFlags::TRANSFER_DST;
        if !caps.supported_usage_flags.contains(need) {
            return Err(ViewerError::Unsupported(
                "swapchain images cannot be blit targets (TRANSFER_DST)".into(),
            ));
        }
        // SAFETY: as above.
        let modes = unsafe {
            host.surface_loader
                .get_physical_device_surface_present_modes(host.physical_device, host.surface)
        }
        .vk("vkGetPhysicalDeviceSurfacePresentModesKHR")?;
        let present_mode = if modes.contains(&mode.vk()) {
            mode.vk()
        } else {
            vk::PresentModeKHR::FIFO
        };
        let mut count = caps.min_image_count + 1;
        if caps.max_image_count > 0 {
            count = count.min(caps.max_image_count);
        }
        let info = vk::SwapchainCreateInfoKHR::default()
            .surface(host.surface)
            .min_image_count(count)
            .image_format(format.format)
            .image_color_space(format.color_space)
            .image_extent(extent)
            .image_array_layers(1)
            .image_usage(need)
            .image_sharing_mode(vk::SharingMode::EXCLUSIVE)
            .pre_transform(caps.current_transform)
            .composite_alpha(vk::CompositeAlphaFlagsKHR::OPAQUE)
            .present_mode(present_mode)
            .clipped(true)
            .old_swapchain(old_raw);
        // SAFETY: valid device and surface; the old swapchain (if any) is retired by
        // this call and destroyed below, after the device finished with it (the caller
        // waits for idle before recreating).
        let created = unsafe { loader.create_swapchain(&info, None) }.vk("vkCreateSwapchainKHR");
        if let Some(o) = old {
            o.destroy(host);
        }
        let raw = created?;
        let mut sc = Swapchain {
            loader,
            raw,
            format: format.format,
            extent,
            images: Vec::new(),
            views: Vec::new(),
            render_done: Vec::new(),
            present_mode,
        };
        match sc.create_views(host) {
            Ok(()) => Ok(Some(sc)),
            Err(e) => {
                sc.destroy(host);
                Err(e)
            }
        }
    }

    fn create_views(&mut self, host: &Host) -> Result<()> {
        // SAFETY: our swapchain.
        self.images =
            unsafe { self.loader.get_swapchain_images(self.raw) }.vk("vkGetSwapchainImagesKHR")?;
        for &image in &self.images {
            let info = vk::ImageViewCreateInfo::default()
                .image(image)
                .view_type(vk::ImageViewType::TYPE_2D)
                .format(self.format)
                .subresource_range(color_range());
            // SAFETY: image of our swapchain.
            let view =
                unsafe { host.device.create_image_view(&info, None) }.vk("vkCreateImageView")?;
            self.views.push(view);
            // SAFETY: valid device.
            let s = unsafe {
                host.device
                    .create_semaphore(&vk::SemaphoreCreateInfo::default(), None)
            }
            .vk("vkCreateSemaphore")?;
            self.render_done.push(s);
        }
        Ok(())
    }

    /// Destroys views, semaphores and the swapchain. The device must be done with them.
    pub fn destroy(self, host: &Host) {
        // SAFETY: ours, unused by the device (caller's promise).
        unsafe {
            for s in self.render_done {
                host.device.destroy_semaphore(s, None);
            }
            for v in self.views {
                host.device.destroy_image_view(v, None);
            }
            self.loader.destroy_swapchain(self.raw, None);
        }
    }
}

/// The one colour mip and layer.
pub fn color_range() -> vk::ImageSubresourceRange {
    vk::ImageSubresourceRange {
        aspect_mask: vk::ImageAspectFlags::COLOR,
        base_mip_level: 0,
        level_count: 1,
        base_array_layer: 0,
        layer_count: 1,
    }
}
