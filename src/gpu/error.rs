//! The one error type of the GPU layer, and the mapping from `vk::Result` at each call.

use ash::vk;

/// Errors from the Vulkan layer. Each carries the name of the call that failed.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The Vulkan loader (`libvulkan.so.1`) could not be loaded.
    #[error(
        "cannot load the Vulkan loader: {0} (install libvulkan1 and a driver, e.g. mesa-vulkan-drivers)"
    )]
    Loader(String),
    /// No physical device is usable (none at all, none matching the filter, or none with
    /// what we need).
    #[error("no usable Vulkan device: {0}")]
    NoDevice(String),
    /// Host or device memory ran out.
    #[error("{call}: out of {kind} memory")]
    OutOfMemory {
        call: &'static str,
        kind: &'static str,
    },
    /// The device was lost (driver crash, reset, hang).
    #[error("{call}: device lost")]
    DeviceLost { call: &'static str },
    /// The device lacks a format, feature, limit or extension we need.
    #[error("unsupported: {0}")]
    Unsupported(String),
    /// A parameter is out of range (empty image, layout that does not match the bricks).
    #[error("invalid {field}: {message}")]
    Invalid { field: String, message: String },
    /// Any other result from a Vulkan call.
    #[error("{call} failed: {result}")]
    Unexpected {
        call: &'static str,
        result: vk::Result,
    },
    /// gpu-allocator refused an allocation or free.
    #[error("gpu-allocator ({what}): {source}")]
    Allocation {
        what: String,
        #[source]
        source: gpu_allocator::AllocationError,
    },
    /// The CPU core refused something (packing a brick set, say).
    #[error(transparent)]
    Core(#[from] crate::core::Error),
    /// Writing an image file failed.
    #[error("{path}: {source}")]
    Image {
        path: std::path::PathBuf,
        #[source]
        source: image::ImageError,
    },
}

impl Error {
    /// Maps the result of the Vulkan call `call`.
    pub fn from_vk(call: &'static str, result: vk::Result) -> Self {
        match result {
            vk::Result::ERROR_OUT_OF_HOST_MEMORY => Error::OutOfMemory { call, kind: "host" },
            vk::Result::ERROR_OUT_OF_DEVICE_MEMORY | vk::Result::ERROR_OUT_OF_POOL_MEMORY => {
                Error::OutOfMemory {
                    call,
                    kind: "device",
                }
            }
            vk::Result::ERROR_DEVICE_LOST => Error::DeviceLost { call },
            vk::Result::ERROR_FEATURE_NOT_PRESENT
            | vk::Result::ERROR_EXTENSION_NOT_PRESENT
            | vk::Result::ERROR_LAYER_NOT_PRESENT
            | vk::Result::ERROR_FORMAT_NOT_SUPPORTED
            | vk::Result::ERROR_INCOMPATIBLE_DRIVER => {
                Error::Unsupported(format!("{call}: {result}"))
            }
            result => Error::Unexpected { call, result },
        }
    }

    /// An `Invalid` error for `field`.
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Invalid {
            field: field.into(),
            message: message.into(),
        }
    }

    /// An allocator error while handling `what`.
    pub fn allocation(what: impl Into<String>, source: gpu_allocator::AllocationError) -> Self {
        match source {
            gpu_allocator::AllocationError::OutOfMemory => Error::OutOfMemory {
                call: "gpu_allocator::Allocator::allocate",
                kind: "device",
            },
            source => Error::Allocation {
                what: what.into(),
                source,
            },
        }
    }
}

/// Result with the GPU [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// `.vk("vkCallName")` on a raw `VkResult` maps it with the call's name.
pub(crate) trait VkResultExt<T> {
    fn vk(self, call: &'static str) -> Result<T>;
}

impl<T> VkResultExt<T> for std::result::Result<T, vk::Result> {
    fn vk(self, call: &'static str) -> Result<T> {
        self.map_err(|r| Error::from_vk(call, r))
    }
}
