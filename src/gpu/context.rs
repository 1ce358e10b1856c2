//! The Vulkan context: instance, physical device, device, one queue and the memory
//! allocator — either created here (and destroyed by [`Context::destroy`]) or borrowed
//! from a host engine (and never destroyed by us).
//!
//! Owned contexts install a debug-utils messenger that records every validation warning
//! and error into a [`ValidationLog`], so tests can fail on any message.

use std::ffi::{CStr, CString, c_void};
use std::sync::{Arc, Mutex, MutexGuard};

use ash::vk;
use gpu_allocator::vulkan::Allocator;

use super::error::{Error, Result, VkResultExt};

/// Whether to enable the Khronos validation layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Validation {
    /// No layer.
    #[default]
    Off,
    /// The layer when it is installed, nothing otherwise.
    IfAvailable,
    /// The layer, or [`Error::Unsupported`] when it is not installed (tests use this).
    Required,
}

/// How to create an owned context.
#[derive(Clone, Debug, Default)]
pub struct ContextDesc {
    /// Application name given to the driver.
    pub app_name: String,
    /// Case-insensitive substring of the device name to pick (`--device NAME`); `None`
    /// takes the first discrete GPU, else integrated, else anything (lavapipe).
    pub device_filter: Option<String>,
    /// Validation layer policy.
    pub validation: Validation,
}

/// Validation and driver messages (warnings and errors) recorded by the messenger.
/// Cloning shares the log.
#[derive(Clone, Debug, Default)]
pub struct ValidationLog(Arc<Mutex<Vec<String>>>);

impl ValidationLog {
    fn lock(&self) -> MutexGuard<'_, Vec<String>> {
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Appends a message.
    pub(crate) fn push(&self, message: String) {
        self.lock().push(message);
    }

    /// A copy of all messages so far.
    pub fn messages(&self) -> Vec<String> {
        self.lock().clone()
    }

    /// Removes and returns all messages so far.
    pub fn take(&self) -> Vec<String> {
        std::mem::take(&mut *self.lock())
    }

    /// True when nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.lock().is_empty()
    }
}

/// Handles a host engine lends us. We use them and never destroy them.
pub struct HostHandles {
    pub entry: ash::Entry,
    pub instance: ash::Instance,
    pub physical_device: vk::PhysicalDevice,
    pub device: ash::Device,
    /// Family of `queue`; must support graphics.
    pub queue_family: u32,
    pub queue: vk::Queue,
    pub allocator: Arc<Mutex<Allocator>>,
    /// True when the host enabled `VK_EXT_debug_utils` on the instance, so we may name
    /// our objects.
    pub debug_utils: bool,
}

struct Messenger {
    loader: ash::ext::debug_utils::Instance,
    raw: vk::DebugUtilsMessengerEXT,
    // Pointed to by the messenger's user data; lives until the messenger is destroyed.
    log: Box<ValidationLog>,
}

/// Instance, device, queue and allocator, owned or borrowed.
pub struct Context {
    entry: ash::Entry,
    instance: ash::Instance,
    physical_device: vk::PhysicalDevice,
    device: ash::Device,
    queue_family: u32,
    queue: vk::Queue,
    properties: vk::PhysicalDeviceProperties,
    timestamp_valid_bits: u32,
    allocator: Arc<Mutex<Allocator>>,
    debug_device: Option<ash::ext::debug_utils::Device>,
    messenger: Option<Messenger>,
    owned: bool,
    log: ValidationLog,
}

/// The Vulkan version sparsevol needs of the instance and the device: 1.3.
pub const REQUIRED_API_VERSION: u32 = vk::API_VERSION_1_3;

/// Device extensions sparsevol needs beyond core Vulkan 1.3: none.
pub const REQUIRED_DEVICE_EXTENSIONS: &[&CStr] = &[];

/// The device features sparsevol needs, the contract between a host that creates its
/// own device and [`Context::from_host`] (and what [`Context::new`] enables itself):
/// Vulkan 1.3 `synchronization2` (barriers, submits, timestamps) and `dynamicRendering`
/// (the offscreen target and [`super::RenderTarget::Dynamic`]); Vulkan 1.2
/// `timelineSemaphore` (staging chunks, frame slots and deferred releases are tagged
/// with timeline values) and `hostQueryReset` (timestamp queries are reset on the host).
///
/// Chain both into `VkDeviceCreateInfo`:
/// ```no_run
/// # use sparsevol::ash::vk;
/// let mut f = sparsevol::gpu::required_device_features();
/// let info = vk::DeviceCreateInfo::default()
///     .push_next(&mut f.vulkan12)
///     .push_next(&mut f.vulkan13);
/// ```
/// A host that needs more features sets them on these structs before chaining.
#[derive(Clone, Copy, Debug)]
pub struct RequiredFeatures {
    /// Vulkan 1.2 features: `timelineSemaphore`, `hostQueryReset`.
    pub vulkan12: vk::PhysicalDeviceVulkan12Features<'static>,
    /// Vulkan 1.3 features: `synchronization2`, `dynamicRendering`.
    pub vulkan13: vk::PhysicalDeviceVulkan13Features<'static>,
}

/// The features a device must be created with for sparsevol; see [`RequiredFeatures`].
pub fn required_device_features() -> RequiredFeatures {
    RequiredFeatures {
        vulkan12: vk::PhysicalDeviceVulkan12Features::default()
            .timeline_semaphore(true)
            .host_query_reset(true),
        vulkan13: vk::PhysicalDeviceVulkan13Features::default()
            .synchronization2(true)
            .dynamic_rendering(true),
    }
}

impl RequiredFeatures {
    /// Names of the required features `physical_device` does not support (empty: it
    /// supports all of them).
    pub fn missing(
        &self,
        instance: &ash::Instance,
        physical_device: vk::PhysicalDevice,
    ) -> Vec<&'static str> {
        let mut f12 = vk::PhysicalDeviceVulkan12Features::default();
        let mut f13 = vk::PhysicalDeviceVulkan13Features::default();
        let mut f2 = vk::PhysicalDeviceFeatures2::default()
            .push_next(&mut f12)
            .push_next(&mut f13);
        // SAFETY: `physical_device` belongs to `instance` (the caller's handles); the
        // chained structs live through the call.
        unsafe { instance.get_physical_device_features2(physical_device, &mut f2) };
        let want = self;
        [
            (
                "timelineSemaphore",
                want.vulkan12.timeline_semaphore,
                f12.timeline_semaphore,
            ),
            (
                "hostQueryReset",
                want.vulkan12.host_query_reset,
                f12.host_query_reset,
            ),
            (
                "synchronization2",
                want.vulkan13.synchronization2,
                f13.synchronization2,
            ),
            (
                "dynamicRendering",
                want.vulkan13.dynamic_rendering,
                f13.dynamic_rendering,
            ),
        ]
        .into_iter()
        .filter(|&(_, w, has)| w == vk::TRUE && has == vk::FALSE)
        .map(|(name, _, _)| name)
        .collect()
    }
}

use super::host::VALIDATION_LAYER;

/// Records a debug-utils message in the [`ValidationLog`] given as user data.
///
/// # Safety
/// Called by the Vulkan loader only: `data` is null or valid for the call, and `user`
/// is null or points to the `ValidationLog` boxed in [`Messenger`].
unsafe extern "system" fn debug_callback(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    types: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    user: *mut c_void,
) -> vk::Bool32 {
    // SAFETY: the loader passes valid callback data for the duration of the call, and
    // `user` is the `ValidationLog` boxed in `Messenger`, alive until the messenger is
    // destroyed.
    let (message, log) = unsafe {
        let message = data
            .as_ref()
            .and_then(|d| d.message_as_c_str())
            .map(|m| m.to_string_lossy().into_owned())
            .unwrap_or_default();
        (message, (user as *const ValidationLog).as_ref())
    };
    let line = format!("[{severity:?} {types:?}] {message}");
    eprintln!("vulkan: {line}");
    if let Some(log) = log {
        log.push(line);
    }
    vk::FALSE
}

/// Debug-utils messenger settings that record warnings and errors into `log` (and print
/// them), for [`Context::new`] and for hosts that create their own instance.
///
/// The returned info points at `log`: keep `log` at a fixed address (e.g. boxed) until
/// the messenger and, when the info is chained into instance creation, the instance
/// are destroyed.
pub fn messenger_info(log: &ValidationLog) -> vk::DebugUtilsMessengerCreateInfoEXT<'static> {
    vk::DebugUtilsMessengerCreateInfoEXT::default()
        .message_severity(
            vk::DebugUtilsMessageSeverityFlagsEXT::WARNING
                | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR,
        )
        .message_type(
            vk::DebugUtilsMessageTypeFlagsEXT::GENERAL
                | vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION
                | vk::DebugUtilsMessageTypeFlagsEXT::PERFORMANCE,
        )
        .pfn_user_callback(Some(debug_callback))
        .user_data(log as *const ValidationLog as *mut c_void)
}

/// Everything created so far in `Context::new`, undone in reverse on failure.
struct Partial {
    instance: Option<ash::Instance>,
    messenger: Option<Messenger>,
    device: Option<ash::Device>,
}

impl Partial {
    fn undo(self) {
        // SAFETY: the handles were created by us in `Context::new` and nothing else
        // uses them; destruction is in reverse order of creation.
        unsafe {
            if let Some(d) = self.device {
                d.destroy_device(None);
            }
            let log = self.messenger.map(|m| {
                m.loader.destroy_debug_utils_messenger(m.raw, None);
                m.log
            });
            if let Some(i) = self.instance {
                i.destroy_instance(None);
            }
            // The instance's own messenger (chained at creation) points at the log
            // until the instance is gone.
            drop(log);
        }
    }
}

impl Context {
    /// Creates an instance (Vulkan 1.3), picks a device and creates a device with one
    /// graphics queue and an allocator.
    pub fn new(desc: &ContextDesc) -> Result<Context> {
        // SAFETY: loading the system Vulkan loader; its initialisation has no
        // preconditions on our side.
        let entry = unsafe { ash::Entry::load() }.map_err(|e| Error::Loader(e.to_string()))?;
        let log = ValidationLog::default();
        let mut partial = Partial {
            instance: None,
            messenger: None,
            device: None,
        };
        match Self::create(&entry, desc, log, &mut partial) {
            Ok(ctx) => Ok(ctx),
            Err(e) => {
                // `entry` (the loaded library) must outlive the undo.
                partial.undo();
                drop(entry);
                Err(e)
            }
        }
    }

    fn create(
        entry: &ash::Entry,
        desc: &ContextDesc,
        log: ValidationLog,
        partial: &mut Partial,
    ) -> Result<Context> {
        // SAFETY: plain queries on a loaded entry.
        let version = unsafe { entry.try_enumerate_instance_version() }
            .vk("vkEnumerateInstanceVersion")?
            .unwrap_or(vk::API_VERSION_1_0);
        if version < REQUIRED_API_VERSION {
            return Err(Error::Unsupported(format!(
                "the Vulkan loader supports {}.{}, we need 1.3",
                vk::api_version_major(version),
                vk::api_version_minor(version)
            )));
        }
        // SAFETY: as above.
        let layers = unsafe { entry.enumerate_instance_layer_properties() }
            .vk("vkEnumerateInstanceLayerProperties")?;
        let has_validation = layers
            .iter()
            .any(|l| l.layer_name_as_c_str() == Ok(VALIDATION_LAYER));
        let validation = match desc.validation {
            Validation::Off => false,
            Validation::IfAvailable => has_validation,
            Validation::Required if has_validation => true,
            Validation::Required => {
                return Err(Error::Unsupported(
                    "the Khronos validation layer is not installed (Debian: vulkan-validationlayers)"
                        .into(),
                ));
            }
        };
        let app_name = CString::new(desc.app_name.as_str()).unwrap_or_default();
        let log_box = Box::new(log.clone());
        // SAFETY: the layer is there when `validation` (checked above); the box keeps the
        // log's address until the `Messenger` that owns it is dropped, after the instance.
        let super::host::CreatedInstance {
            instance,
            debug_utils,
        } = unsafe { super::host::create_instance(entry, &app_name, validation, &[], &log_box) }?;
        partial.instance = Some(instance.clone());

        if debug_utils {
            let loader = ash::ext::debug_utils::Instance::new(entry, &instance);
            // SAFETY: valid instance with debug-utils enabled; the user data (the boxed
            // log) outlives the messenger, see `Messenger`.
            let raw =
                unsafe { loader.create_debug_utils_messenger(&messenger_info(&log_box), None) }
                    .vk("vkCreateDebugUtilsMessengerEXT")?;
            partial.messenger = Some(Messenger {
                loader,
                raw,
                log: log_box,
            });
        }

        let super::host::Picked {
            physical_device,
            properties,
            queue_family,
            timestamp_valid_bits,
            ..
        } = super::host::pick_physical_device(
            &instance,
            desc.device_filter.as_deref(),
            "graphics queue",
            &|_, _| true,
        )?;

        // SAFETY: `physical_device` and `queue_family` come from this instance; the
        // device is destroyed before it (`Partial`, `Context::destroy`).
        let (device, queue) =
            unsafe { super::host::create_device(&instance, physical_device, queue_family, &[]) }?;
        partial.device = Some(device.clone());
        let allocator = super::host::create_allocator(&instance, &device, physical_device)?;

        let debug_device =
            debug_utils.then(|| ash::ext::debug_utils::Device::new(&instance, &device));
        let ctx = Context {
            entry: entry.clone(),
            instance,
            physical_device,
            device,
            queue_family,
            queue,
            properties,
            timestamp_valid_bits,
            allocator: Arc::new(Mutex::new(allocator)),
            debug_device,
            messenger: partial.messenger.take(),
            owned: true,
            log,
        };
        partial.device = None;
        partial.instance = None;
        ctx.name(ctx.queue, "sparsevol queue");
        Ok(ctx)
    }

    /// Wraps a host's handles. [`Context::destroy`] will not destroy any of them.
    ///
    /// # Safety
    /// The handles are valid and belong together (device of `physical_device` of
    /// `instance`, `queue` of `queue_family` of `device`, the allocator made for that
    /// device); the device supports [`REQUIRED_API_VERSION`] and was created with
    /// [`required_device_features`] and [`REQUIRED_DEVICE_EXTENSIONS`] enabled; they outlive the
    /// context and everything made with it; the host does not submit to `queue` from
    /// another thread while a sparsevol call that submits (the offscreen host) runs.
    pub unsafe fn from_host(host: HostHandles) -> Result<Context> {
        // SAFETY: the host guarantees valid handles from one instance.
        let properties = unsafe {
            host.instance
                .get_physical_device_properties(host.physical_device)
        };
        // SAFETY: as above.
        let families = unsafe {
            host.instance
                .get_physical_device_queue_family_properties(host.physical_device)
        };
        let family = families
            .get(host.queue_family as usize)
            .ok_or_else(|| Error::invalid("queue_family", "not a family of this device"))?;
        if !family.queue_flags.contains(vk::QueueFlags::GRAPHICS) {
            return Err(Error::invalid("queue_family", "must support graphics"));
        }
        let debug_device = host
            .debug_utils
            .then(|| ash::ext::debug_utils::Device::new(&host.instance, &host.device));
        Ok(Context {
            entry: host.entry,
            instance: host.instance,
            physical_device: host.physical_device,
            device: host.device,
            queue_family: host.queue_family,
            queue: host.queue,
            properties,
            timestamp_valid_bits: family.timestamp_valid_bits,
            allocator: host.allocator,
            debug_device,
            messenger: None,
            owned: false,
            log: ValidationLog::default(),
        })
    }

    /// The Vulkan loader entry points.
    pub fn entry(&self) -> &ash::Entry {
        &self.entry
    }

    /// The instance.
    pub fn instance(&self) -> &ash::Instance {
        &self.instance
    }

    /// The physical device.
    pub fn physical_device(&self) -> vk::PhysicalDevice {
        self.physical_device
    }

    /// The logical device.
    pub fn device(&self) -> &ash::Device {
        &self.device
    }

    /// The family of [`Context::queue`].
    pub fn queue_family(&self) -> u32 {
        self.queue_family
    }

    /// The one queue everything is submitted to.
    pub fn queue(&self) -> vk::Queue {
        self.queue
    }

    /// Properties (and limits) of the physical device.
    pub fn properties(&self) -> &vk::PhysicalDeviceProperties {
        &self.properties
    }

    /// Valid bits of timestamps on the queue family (0: no timestamps).
    pub fn timestamp_valid_bits(&self) -> u32 {
        self.timestamp_valid_bits
    }

    /// The device's name as the driver reports it.
    pub fn device_name(&self) -> String {
        self.properties
            .device_name_as_c_str()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    }

    /// The log of validation messages (empty for host contexts: the host owns the
    /// messenger).
    pub fn validation_log(&self) -> ValidationLog {
        self.log.clone()
    }

    /// Nanoseconds per timestamp tick, or `None` when the queue has no timestamps.
    pub fn timestamp_period(&self) -> Option<f64> {
        (self.timestamp_valid_bits > 0 && self.properties.limits.timestamp_period > 0.0)
            .then_some(self.properties.limits.timestamp_period as f64)
    }

    /// The shared allocator.
    pub fn allocator(&self) -> MutexGuard<'_, Allocator> {
        self.allocator.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A handle on the shared allocator, to lend it on (for example to a
    /// [`HostHandles`] of a nested renderer). Drop it before [`Context::destroy`].
    pub fn shared_allocator(&self) -> Arc<Mutex<Allocator>> {
        self.allocator.clone()
    }

    /// Gives `object` a debug name (no-op without debug-utils).
    pub fn name<H: vk::Handle>(&self, object: H, name: &str) {
        let Some(d) = &self.debug_device else {
            return;
        };
        let Ok(name) = CString::new(name) else {
            return;
        };
        let info = vk::DebugUtilsObjectNameInfoEXT::default()
            .object_handle(object)
            .object_name(&name);
        // SAFETY: `object` is a handle of this device; naming is advisory, so a failure
        // is ignored.
        let _ = unsafe { d.set_debug_utils_object_name(&info) };
    }

    /// Waits until the device is idle.
    pub fn wait_idle(&self) -> Result<()> {
        // SAFETY: valid device; no other thread of ours submits meanwhile.
        unsafe { self.device.device_wait_idle() }.vk("vkDeviceWaitIdle")
    }

    /// Destroys what this context created (allocator, device, messenger, instance, in
    /// that order); a host context destroys nothing. Live allocations are recorded in
    /// the validation log as leaks (by name) before the allocator and the device go.
    /// When the allocator is still shared (a [`Context::shared_allocator`] handle is
    /// alive), that is logged and nothing is destroyed.
    ///
    /// # Safety
    /// Every object made with this context (renderers, offscreen hosts, buffers,
    /// images) is destroyed already; for a host context nothing is done.
    pub unsafe fn destroy(self) {
        if !self.owned {
            return;
        }
        if let Err(e) = self.wait_idle() {
            self.log.push(format!("[context] destroy: {e}"));
        }
        let Context {
            entry,
            instance,
            device,
            allocator,
            messenger,
            log,
            ..
        } = self;
        let Ok(allocator) = Arc::try_unwrap(allocator) else {
            log.push(
                "[context] destroy: the allocator is still shared; device not destroyed".into(),
            );
            return;
        };
        let allocator = allocator.into_inner().unwrap_or_else(|e| e.into_inner());
        let report = allocator.generate_report();
        let leaked = !report.allocations.is_empty();
        if leaked {
            let names: Vec<_> = report.allocations.iter().map(|a| a.name.clone()).collect();
            log.push(format!(
                "[context] leak: {} allocations still live: {names:?}",
                names.len()
            ));
        }
        drop(allocator);
        // SAFETY: we created device, messenger and instance; the device is idle, and all
        // allocator memory is released above. Reverse order of creation.
        unsafe {
            device.destroy_device(None);
            let boxed_log = messenger.map(|m| {
                m.loader.destroy_debug_utils_messenger(m.raw, None);
                m.log
            });
            instance.destroy_instance(None);
            // See `Partial::undo`: the instance's chained messenger uses the log too.
            drop(boxed_log);
        }
        // The loader library goes last.
        drop(entry);
    }
}
