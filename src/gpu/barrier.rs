//! Layout transitions and memory dependencies as a few named helpers, with exact stages
//! and access masks, batched into one `vkCmdPipelineBarrier2` (synchronization2, core in
//! Vulkan 1.3) per [`Barriers::record`]. Each barrier carries its own stages.
//!
//! An [`ImageState`] names what an image was or will be used for; the conversion to
//! layout, stage and access is a pure function ([`ImageState::info`]).

use ash::vk;

use super::image::COLOR_RANGE;

/// A use of an image between barriers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageState {
    /// Content undefined (fresh image, or we do not need what it holds).
    Undefined,
    /// Destination of `vkCmdCopyBufferToImage` / clears.
    TransferDst,
    /// Source of `vkCmdCopyImageToBuffer`.
    TransferSrc,
    /// Sampled by the fragment shader.
    FragmentShaderRead,
    /// Colour attachment written (and blended, so read) by draws.
    ColorAttachment,
}

/// Layout, stage and access of one use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StateInfo {
    pub layout: vk::ImageLayout,
    pub stage: vk::PipelineStageFlags2,
    /// Every access of the use (the destination side of a barrier).
    pub access: vk::AccessFlags2,
    /// The writes among them (the source side: only writes need to be made available).
    pub writes: vk::AccessFlags2,
}

impl ImageState {
    /// The layout, stage and access masks of this use.
    pub const fn info(self) -> StateInfo {
        match self {
            ImageState::Undefined => StateInfo {
                layout: vk::ImageLayout::UNDEFINED,
                stage: vk::PipelineStageFlags2::NONE,
                access: vk::AccessFlags2::NONE,
                writes: vk::AccessFlags2::NONE,
            },
            ImageState::TransferDst => StateInfo {
                layout: vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                stage: vk::PipelineStageFlags2::COPY,
                access: vk::AccessFlags2::TRANSFER_WRITE,
                writes: vk::AccessFlags2::TRANSFER_WRITE,
            },
            ImageState::TransferSrc => StateInfo {
                layout: vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                stage: vk::PipelineStageFlags2::COPY,
                access: vk::AccessFlags2::TRANSFER_READ,
                writes: vk::AccessFlags2::NONE,
            },
            ImageState::FragmentShaderRead => StateInfo {
                layout: vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL,
                stage: vk::PipelineStageFlags2::FRAGMENT_SHADER,
                access: vk::AccessFlags2::SHADER_SAMPLED_READ,
                writes: vk::AccessFlags2::NONE,
            },
            ImageState::ColorAttachment => StateInfo {
                layout: vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL,
                stage: vk::PipelineStageFlags2::COLOR_ATTACHMENT_OUTPUT,
                access: vk::AccessFlags2::from_raw(
                    vk::AccessFlags2::COLOR_ATTACHMENT_READ.as_raw()
                        | vk::AccessFlags2::COLOR_ATTACHMENT_WRITE.as_raw(),
                ),
                writes: vk::AccessFlags2::COLOR_ATTACHMENT_WRITE,
            },
        }
    }
}

/// One image transition.
#[derive(Clone, Copy, Debug)]
pub struct ImageTransition {
    pub image: vk::Image,
    pub from: ImageState,
    pub to: ImageState,
}

/// `image` from `from` to the transfer destination layout (before uploads).
pub fn to_transfer_dst(image: vk::Image, from: ImageState) -> ImageTransition {
    ImageTransition {
        image,
        from,
        to: ImageState::TransferDst,
    }
}

/// `image` from `from` to shader-read in the fragment shader (after uploads).
pub fn to_shader_read(image: vk::Image, from: ImageState) -> ImageTransition {
    ImageTransition {
        image,
        from,
        to: ImageState::FragmentShaderRead,
    }
}

/// `image` from `from` to the transfer source layout (before readback).
pub fn to_transfer_src(image: vk::Image, from: ImageState) -> ImageTransition {
    ImageTransition {
        image,
        from,
        to: ImageState::TransferSrc,
    }
}

/// `image` from `from` to colour attachment (before rendering).
pub fn to_color_attachment(image: vk::Image, from: ImageState) -> ImageTransition {
    ImageTransition {
        image,
        from,
        to: ImageState::ColorAttachment,
    }
}

/// A batch of transitions and global memory dependencies, recorded as one barrier.
#[derive(Default)]
pub struct Barriers {
    memory: Vec<vk::MemoryBarrier2<'static>>,
    images: Vec<vk::ImageMemoryBarrier2<'static>>,
}

impl Barriers {
    /// An empty batch.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds an image transition.
    pub fn image(mut self, t: ImageTransition) -> Self {
        let (a, b) = (t.from.info(), t.to.info());
        self.images.push(
            vk::ImageMemoryBarrier2::default()
                .src_stage_mask(a.stage)
                .dst_stage_mask(b.stage)
                .src_access_mask(a.writes)
                .dst_access_mask(b.access)
                .old_layout(a.layout)
                .new_layout(b.layout)
                .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                .image(t.image)
                .subresource_range(COLOR_RANGE),
        );
        self
    }

    /// Makes transfer writes (a copy into a readback buffer) visible to host reads.
    pub fn transfer_to_host(mut self) -> Self {
        self.memory.push(
            vk::MemoryBarrier2::default()
                .src_stage_mask(vk::PipelineStageFlags2::COPY)
                .src_access_mask(vk::AccessFlags2::TRANSFER_WRITE)
                .dst_stage_mask(vk::PipelineStageFlags2::HOST)
                .dst_access_mask(vk::AccessFlags2::HOST_READ),
        );
        self
    }

    /// True when nothing was added.
    pub fn is_empty(&self) -> bool {
        self.memory.is_empty() && self.images.is_empty()
    }

    /// Records the batch (nothing when empty).
    ///
    /// # Safety
    /// `cb` must be in the recording state, outside a render pass (our transitions are
    /// not self-dependencies), and the images must belong to `device`.
    pub unsafe fn record(self, device: &ash::Device, cb: vk::CommandBuffer) {
        if self.is_empty() {
            return;
        }
        let info = vk::DependencyInfo::default()
            .memory_barriers(&self.memory)
            .image_memory_barriers(&self.images);
        // SAFETY: the caller's contract; the barrier arrays live through the call, and
        // synchronization2 is enabled on every device we run on (Vulkan 1.3).
        unsafe { device.cmd_pipeline_barrier2(cb, &info) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upload_transition_masks() {
        let b = Barriers::new().image(to_transfer_dst(vk::Image::null(), ImageState::Undefined));
        assert_eq!(b.images[0].src_stage_mask, vk::PipelineStageFlags2::NONE);
        assert_eq!(b.images[0].dst_stage_mask, vk::PipelineStageFlags2::COPY);
        assert_eq!(
            b.images[0].dst_access_mask,
            vk::AccessFlags2::TRANSFER_WRITE
        );
        let b = Barriers::new().image(to_shader_read(vk::Image::null(), ImageState::TransferDst));
        assert_eq!(
            b.images[0].src_access_mask,
            vk::AccessFlags2::TRANSFER_WRITE
        );
        assert_eq!(
            b.images[0].dst_access_mask,
            vk::AccessFlags2::SHADER_SAMPLED_READ
        );
        assert_eq!(
            b.images[0].dst_stage_mask,
            vk::PipelineStageFlags2::FRAGMENT_SHADER
        );
        assert_eq!(
            b.images[0].new_layout,
            vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL
        );
    }
}
