//! The viewer's own Vulkan device, created the way an engine would create it: an
//! instance with the window system's surface extensions, a debug messenger of our own,
//! a device with `VK_KHR_swapchain` and a queue that can present to the window's
//! surface, and the allocator. The renderer only borrows these (see `scene`).

use std::sync::{Arc, Mutex};

use ash::vk;
use gpu_allocator::vulkan::Allocator;
use raw_window_handle::{HasDisplayHandle, HasWindowHandle};

use super::error::{Result, ViewerError, VkExt};

use crate::gpu::host::VALIDATION_LAYER;

use crate::gpu::ValidationLog;
use crate::gpu::context::messenger_info;

/// Instance, surface, device, queue and allocator of the window.
pub struct Host {
    pub entry: ash::Entry,
    pub instance: ash::Instance,
    pub surface_loader: ash::khr::surface::Instance,
    pub surface: vk::SurfaceKHR,
    pub physical_device: vk::PhysicalDevice,
    pub device: ash::Device,
    pub queue_family: u32,
    pub queue: vk::Queue,
    pub allocator: Option<Arc<Mutex<Allocator>>>,
    pub debug_utils: bool,
    pub device_name: String,
    messenger: Option<(ash::ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
    /// Pointed to by the messenger; dropped after the instance.
    log_box: Box<ValidationLog>,
}

/// What is made so far, undone in reverse when a later step fails.
#[derive(Default)]
struct Partial {
    instance: Option<ash::Instance>,
    messenger: Option<(ash::ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
    surface: Option<(ash::khr::surface::Instance, vk::SurfaceKHR)>,
    device: Option<ash::Device>,
}

impl Partial {
    fn undo(self) {
        // SAFETY: everything here was created by `Host::new` and is used by nothing
        // else; reverse order of creation.
        unsafe {
            if let Some(d) = self.device {
                d.destroy_device(None);
            }
            if let Some((l, s)) = self.surface {
                l.destroy_surface(s, None);
            }
            if let Some((l, m)) = self.messenger {
                l.destroy_debug_utils_messenger(m, None);
            }
            if let Some(i) = self.instance {
                i.destroy_instance(None);
            }
        }
    }
}

impl Host {
    /// Creates everything for `window`; `validation` requires the Khronos layer and
    /// records its messages into `log`.
    pub fn new(
        window: &(impl HasDisplayHandle + HasWindowHandle),
        validation: bool,
        device_filter: Option<&str>,
        log: ValidationLog,
    ) -> Result<Host> {
        // SAFETY: loading the system's Vulkan loader.
        let entry = unsafe { ash::Entry::load() }
            .map_err(|e| ViewerError::Unsupported(format!("Vulkan loader: {e}")))?;
        let log_box = Box::new(log);
        let mut partial = Partial::default();
        match Self::create(
            entry.clone(),
            window,
            validation,
            device_filter,
            &log_box,
            &mut partial,
        ) {
            Ok(parts) => Ok(Host { log_box, ..parts }),
            Err(e) => {
                partial.undo();
                Err(e)
            }
        }
    }

    fn create(
        entry: ash::Entry,
        window: &(impl HasDisplayHandle + HasWindowHandle),
        validation: bool,
        device_filter: Option<&str>,
        log_box: &ValidationLog,
        partial: &mut Partial,
    ) -> Result<Host> {
        let display = window
            .display_handle()
            .map_err(|e| ViewerError::Window(format!("display handle: {e}")))?
            .as_raw();
        let window_raw = window
            .window_handle()
            .map_err(|e| ViewerError::Window(format!("window handle: {e}")))?
            .as_raw();
        let extensions = ash_window::enumerate_required_extensions(display)
            .vk("vkEnumerateInstanceExtensionProperties (surface)")?;
        if validation {
            // SAFETY: plain query on a loaded entry.
            let have = unsafe { entry.enumerate_instance_layer_properties() }
                .vk("vkEnumerateInstanceLayerProperties")?;
            if !have
                .iter()
                .any(|l| l.layer_name_as_c_str() == Ok(VALIDATION_LAYER))
            {
                return Err(ViewerError::Unsupported(
                    "--validation: the Khronos validation layer is not installed (Debian: vulkan-validationlayers)".into(),
                ));
            }
        }
        // SAFETY: the layer is there when `validation` (checked above); `log_box` is the
        // viewer's boxed log, which outlives the host.
        let crate::gpu::host::CreatedInstance {
            instance,
            debug_utils,
        } = unsafe {
            crate::gpu::host::create_instance(
                &entry,
                c"sparsevol view",
                validation,
                extensions,
                log_box,
            )
        }?;
        partial.instance = Some(instance.clone());
        if debug_utils {
            let loader = ash::ext::debug_utils::Instance::new(&entry, &instance);
            // SAFETY: valid instance with debug-utils; the log outlives the messenger.
            let m = unsafe { loader.create_debug_utils_messenger(&messenger_info(log_box), None) }
                .vk("vkCreateDebugUtilsMessengerEXT")?;
            partial.messenger = Some((loader, m));
        }
        let surface_loader = ash::khr::surface::Instance::new(&entry, &instance);
        // SAFETY: the handles come from a live window that outlives the surface (the
        // viewer destroys the host before the window).
        let surface =
            unsafe { ash_window::create_surface(&entry, &instance, display, window_raw, None) }
                .vk("vkCreateSurfaceKHR")?;
        partial.surface = Some((surface_loader.clone(), surface));

        let picked = crate::gpu::host::pick_physical_device(
            &instance,
            device_filter,
            "graphics queue that can present to this window",
            // SAFETY: plain query; `family` is a queue family of `pd`.
            &|pd, family| unsafe {
                surface_loader
                    .get_physical_device_surface_support(pd, family, surface)
                    .unwrap_or(false)
            },
        )?;
        let (physical_device, queue_family, device_name) =
            (picked.physical_device, picked.queue_family, picked.name);
        // The renderer's extensions and features (the embedding contract) plus the
        // swapchain.
        // SAFETY: physical device and family of this instance; the device is destroyed
        // before it (`Partial`, `Host::destroy`).
        let (device, queue) = unsafe {
            crate::gpu::host::create_device(
                &instance,
                physical_device,
                queue_family,
                &[ash::khr::swapchain::NAME],
            )
        }?;
        partial.device = Some(device.clone());
        let allocator = crate::gpu::host::create_allocator(&instance, &device, physical_device)?;
        let messenger = partial.messenger.take();
        partial.device = None;
        partial.surface = None;
        partial.instance = None;
        Ok(Host {
            entry,
            instance,
            surface_loader,
            surface,
            physical_device,
            device,
            queue_family,
            queue,
            allocator: Some(Arc::new(Mutex::new(allocator))),
            debug_utils,
            device_name,
            messenger,
            log_box: Box::default(),
        })
    }

    /// Destroys allocator, device, surface, messenger and instance, in that order. Every
    /// user of the allocator must have dropped its handle; the device must be idle.
    pub fn destroy(mut self) {
        if let Some(a) = self.allocator.take() {
            match Arc::try_unwrap(a) {
                Ok(m) => drop(m.into_inner().unwrap_or_else(|e| e.into_inner())),
                Err(_) => {
                    self.log_box
                        .push("[viewer] allocator still shared at teardown; device kept".into());
                    return;
                }
            }
        }
        // SAFETY: ours, idle, reverse order of creation; the log box outlives both
        // messengers (the instance's chained one too).
        unsafe {
            self.device.destroy_device(None);
            self.surface_loader.destroy_surface(self.surface, None);
            if let Some((l, m)) = self.messenger.take() {
                l.destroy_debug_utils_messenger(m, None);
            }
            self.instance.destroy_instance(None);
        }
    }
}
