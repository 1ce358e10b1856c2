//! The device half of creating a Vulkan device for the renderer, shared by
//! [`super::Context::new`] and hosts that make their own device (the viewer): the choice
//! of physical device ([`REQUIRED_API_VERSION`], [`required_device_features`], the
//! host's queue needs, discrete before integrated before CPU), one queue
//! of one family, the renderer's [`REQUIRED_DEVICE_EXTENSIONS`] plus the host's own,
//! [`required_device_features`], and the gpu-allocator over it. Each function returns
//! what it made; on an error nothing of it is left (the caller destroys what came
//! before, in reverse order).

use std::ffi::{CStr, c_char};

use ash::vk;
use gpu_allocator::vulkan::{Allocator, AllocatorCreateDesc};

use super::context::{REQUIRED_API_VERSION, REQUIRED_DEVICE_EXTENSIONS, required_device_features};
use super::context::{ValidationLog, messenger_info};
use super::error::{Error, Result, VkResultExt};

/// The Khronos validation layer.
pub const VALIDATION_LAYER: &CStr = c"VK_LAYER_KHRONOS_validation";

/// An instance [`create_instance`] made.
pub struct CreatedInstance {
    pub instance: ash::Instance,
    /// `VK_EXT_debug_utils` is enabled (object names, messengers); a messenger chained
    /// into the create info reports into the log during creation and destruction.
    pub debug_utils: bool,
}

/// An instance for [`REQUIRED_API_VERSION`] with `extra_extensions` (a window's surface
/// extensions), `VK_EXT_debug_utils` where available, and with `validation` the Khronos
/// layer plus synchronization validation where the layer offers it. Messages during
/// creation and destruction go to `log`.
///
/// # Safety
/// With `validation` the layer is installed (the caller checked and said so clearly
/// otherwise); `log` stays at its address until the instance is destroyed (box it);
/// the caller destroys the instance last.
pub unsafe fn create_instance(
    entry: &ash::Entry,
    app_name: &CStr,
    validation: bool,
    extra_extensions: &[*const c_char],
    log: &ValidationLog,
) -> Result<CreatedInstance> {
    // SAFETY: plain queries on a loaded entry.
    let available = unsafe { entry.enumerate_instance_extension_properties(None) }
        .vk("vkEnumerateInstanceExtensionProperties")?;
    let debug_utils = available
        .iter()
        .any(|e| e.extension_name_as_c_str() == Ok(ash::ext::debug_utils::NAME));
    let mut extensions = extra_extensions.to_vec();
    if debug_utils {
        extensions.push(ash::ext::debug_utils::NAME.as_ptr());
    }
    let mut layers = Vec::new();
    let mut sync_validation = false;
    if validation {
        layers.push(VALIDATION_LAYER.as_ptr());
        // SAFETY: as above, for the layer's own extensions.
        let layer_ext =
            unsafe { entry.enumerate_instance_extension_properties(Some(VALIDATION_LAYER)) }
                .vk("vkEnumerateInstanceExtensionProperties")?;
        if layer_ext
            .iter()
            .any(|e| e.extension_name_as_c_str() == Ok(ash::ext::validation_features::NAME))
        {
            extensions.push(ash::ext::validation_features::NAME.as_ptr());
            sync_validation = true;
        }
    }
    let app = vk::ApplicationInfo::default()
        .application_name(app_name)
        .engine_name(c"sparsevol")
        .api_version(REQUIRED_API_VERSION);
    let mut chained = messenger_info(log);
    let enables = [vk::ValidationFeatureEnableEXT::SYNCHRONIZATION_VALIDATION];
    let mut features = vk::ValidationFeaturesEXT::default().enabled_validation_features(&enables);
    let mut info = vk::InstanceCreateInfo::default()
        .application_info(&app)
        .enabled_layer_names(&layers)
        .enabled_extension_names(&extensions);
    if debug_utils {
        info = info.push_next(&mut chained);
    }
    if sync_validation {
        info = info.push_next(&mut features);
    }
    // SAFETY: `info` and everything it points to live until the call returns; the
    // caller's contract for `log`.
    let instance = unsafe { entry.create_instance(&info, None) }.vk("vkCreateInstance")?;
    Ok(CreatedInstance {
        instance,
        debug_utils,
    })
}

/// A device with one queue of `queue_family` and the renderer's extensions and
/// features, plus `extra_extensions` (say, `VK_KHR_swapchain`); returns it and its queue.
///
/// # Safety
/// `physical_device` belongs to `instance` and has `queue_family`; the caller destroys
/// the device (after everything made with it) before the instance.
pub unsafe fn create_device(
    instance: &ash::Instance,
    physical_device: vk::PhysicalDevice,
    queue_family: u32,
    extra_extensions: &[&CStr],
) -> Result<(ash::Device, vk::Queue)> {
    let priorities = [1.0f32];
    let queues = [vk::DeviceQueueCreateInfo::default()
        .queue_family_index(queue_family)
        .queue_priorities(&priorities)];
    let extensions: Vec<_> = extra_extensions
        .iter()
        .chain(REQUIRED_DEVICE_EXTENSIONS.iter())
        .map(|e| e.as_ptr())
        .collect();
    // The one list of what we need, shared with hosts that create their own device.
    let mut features = required_device_features();
    let info = vk::DeviceCreateInfo::default()
        .queue_create_infos(&queues)
        .enabled_extension_names(&extensions)
        .push_next(&mut features.vulkan12)
        .push_next(&mut features.vulkan13);
    // SAFETY: the caller's contract; `info` lives through the call.
    let device =
        unsafe { instance.create_device(physical_device, &info, None) }.vk("vkCreateDevice")?;
    // SAFETY: the family and index were requested at device creation.
    let queue = unsafe { device.get_device_queue(queue_family, 0) };
    Ok((device, queue))
}

/// The gpu-allocator for `device` (no buffer device address, default block sizes).
pub fn create_allocator(
    instance: &ash::Instance,
    device: &ash::Device,
    physical_device: vk::PhysicalDevice,
) -> Result<Allocator> {
    Allocator::new(&AllocatorCreateDesc {
        instance: instance.clone(),
        device: device.clone(),
        physical_device,
        debug_settings: Default::default(),
        buffer_device_address: false,
        allocation_sizes: Default::default(),
    })
    .map_err(|e| Error::allocation("allocator creation", e))
}

/// The physical device [`pick_physical_device`] chose.
#[derive(Clone, Debug)]
pub struct Picked {
    pub physical_device: vk::PhysicalDevice,
    pub properties: vk::PhysicalDeviceProperties,
    /// The first graphics family `family_ok` accepted.
    pub queue_family: u32,
    pub timestamp_valid_bits: u32,
    pub name: String,
}

fn device_type_rank(t: vk::PhysicalDeviceType) -> u32 {
    match t {
        vk::PhysicalDeviceType::DISCRETE_GPU => 0,
        vk::PhysicalDeviceType::INTEGRATED_GPU => 1,
        vk::PhysicalDeviceType::VIRTUAL_GPU => 2,
        vk::PhysicalDeviceType::CPU => 3,
        _ => 4,
    }
}

/// The best device of `instance` whose name contains `filter` (case-insensitive), that
/// has Vulkan [`REQUIRED_API_VERSION`], the [`required_device_features`] and a graphics
/// queue family that `family_ok(device, family)` accepts (a windowed host asks for
/// presentation support there); `family_need` names that need in the error, which
/// lists every device and why each was rejected.
pub fn pick_physical_device(
    instance: &ash::Instance,
    filter: Option<&str>,
    family_need: &str,
    family_ok: &dyn Fn(vk::PhysicalDevice, u32) -> bool,
) -> Result<Picked> {
    // SAFETY: valid instance.
    let devices =
        unsafe { instance.enumerate_physical_devices() }.vk("vkEnumeratePhysicalDevices")?;
    if devices.is_empty() {
        return Err(Error::NoDevice(
            "the Vulkan loader reports no device (for a CPU device install mesa-vulkan-drivers, which brings lavapipe)".into(),
        ));
    }
    let mut names = Vec::new();
    let mut candidates = Vec::new();
    let mut rejected = Vec::new();
    for &pd in &devices {
        // SAFETY: `pd` comes from this instance.
        let props = unsafe { instance.get_physical_device_properties(pd) };
        let name = props
            .device_name_as_c_str()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        names.push(name.clone());
        if let Some(f) = filter
            && !name.to_lowercase().contains(&f.to_lowercase())
        {
            continue;
        }
        if props.api_version < REQUIRED_API_VERSION {
            rejected.push(format!("{name}: Vulkan 1.3 required"));
            continue;
        }
        let missing = required_device_features().missing(instance, pd);
        if !missing.is_empty() {
            rejected.push(format!("{name}: lacks {}", missing.join(", ")));
            continue;
        }
        // SAFETY: as above.
        let families = unsafe { instance.get_physical_device_queue_family_properties(pd) };
        let Some((family, fp)) = families.iter().enumerate().find(|(i, f)| {
            f.queue_flags.contains(vk::QueueFlags::GRAPHICS) && family_ok(pd, *i as u32)
        }) else {
            rejected.push(format!("{name}: no {family_need}"));
            continue;
        };
        candidates.push(Picked {
            physical_device: pd,
            properties: props,
            queue_family: family as u32,
            timestamp_valid_bits: fp.timestamp_valid_bits,
            name,
        });
    }
    candidates.sort_by_key(|c| device_type_rank(c.properties.device_type));
    candidates.into_iter().next().ok_or_else(|| {
        let why = match filter {
            Some(f) if rejected.is_empty() => format!("no device name contains `{f}`"),
            _ => format!("rejected: {}", rejected.join("; ")),
        };
        Error::NoDevice(format!("{why}; available: {}", names.join(", ")))
    })
}
