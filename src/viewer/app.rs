//! The window and its frame loop: winit events → camera and panel, re-brick requests
//! to the worker, finished brick sets to the scene, then per frame: acquire, record
//! (scene, blit, egui), submit, present, with `frames_in_flight` command buffers and
//! fences. Also carries out `--script` commands and collects the `--report`.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use ash::vk;
use winit::application::ApplicationHandler;
use winit::event::{ElementState, MouseButton, MouseScrollDelta, WindowEvent};
use winit::event_loop::{ActiveEventLoop, ControlFlow};
use winit::keyboard::{Key, ModifiersState, NamedKey};
use winit::window::{Window, WindowId};

use crate::core::Volume;
use crate::core::pyramid::Pyramid;

use super::ViewerDesc;
use super::camera::{ViewCamera, slices_for};
use super::error::{Result, ViewerError, VkExt};
use super::host::Host;
use super::panel::{self, Action, Hud, PanelState};
use super::rebrick::{Bricked, Done, Rebricker, Request};
use super::report::{EditReport, Report, percentiles};
use super::scene::Scene;
use super::script::{Command, Line};
use super::swapchain::{Swapchain, color_range, pick_format};
use crate::gpu::ValidationLog;

/// Per frame in flight.
struct Slot {
    cb: vk::CommandBuffer,
    fence: vk::Fence,
    acquired: vk::Semaphore,
}

/// Everything that exists once the window does.
struct Gpu {
    window: Arc<Window>,
    host: Host,
    format: vk::SurfaceFormatKHR,
    swapchain: Option<Swapchain>,
    scene: Option<Scene>,
    egui_renderer: Option<egui_ash_renderer::Renderer<egui_ash_renderer::allocator::GpuAllocator>>,
    egui_state: egui_winit::State,
    pool: vk::CommandPool,
    egui_pool: vk::CommandPool,
    slots: Vec<Slot>,
    frame: usize,
    stale: bool,
    present_mode: super::swapchain::PresentMode,
}

/// An edit on its way from command to screen.
struct Edit {
    id: u64,
    command: String,
    applied_at: Instant,
    /// Filled in when its brick set (or a newer one) was handed to the renderer; it is
    /// on screen at the first present of a frame that drew that set complete.
    ready: Option<EditReport>,
    /// When the set went to the renderer.
    handed_at: Option<Instant>,
}

/// Where the script is.
#[derive(Default)]
struct ScriptState {
    next: usize,
    wait_frames: u32,
    /// Frames spent waiting for the window to reach a `size`.
    size_wait: u32,
    want_size: Option<(u32, u32)>,
}

pub(super) struct App {
    desc: ViewerDesc,
    /// The volume the bricks are uploaded from: a chunked source's chunk-backed
    /// snapshot changes with every brick set (dims, range and affine do not).
    volume: Arc<Volume>,
    /// The in-memory volume's pyramid (a chunked source's lives on the worker, kept up
    /// to date with the chunks each colormap reads).
    pyramid: Option<Arc<Pyramid>>,
    rebricker: Rebricker,
    /// Chunks read from a chunked source so far.
    chunks_read: Option<u64>,
    log: ValidationLog,
    gpu: Option<Gpu>,
    egui_ctx: egui::Context,
    camera: ViewCamera,
    panel: PanelState,
    hist: Vec<f32>,
    hud: Hud,
    next_edit: u64,
    inflight: Option<u64>,
    edits: Vec<Edit>,
    done_edits: Vec<EditReport>,
    script: ScriptState,
    screenshot: Option<PathBuf>,
    screenshots: Vec<(PathBuf, u32, u32)>,
    shot_counter: u32,
    quit: bool,
    // Input.
    cursor: Option<(f64, f64)>,
    drag: Option<MouseButton>,
    modifiers: ModifiersState,
    // Timing.
    last_present: Option<Instant>,
    frame_ms: Vec<f64>,
    rebrick_frame_ms: Vec<f64>,
    uploaded_since_apply: u64,
    fps_window: Vec<f64>,
    pub(super) error: Option<ViewerError>,
}

impl App {
    /// The app for `desc` bricking `what`; `volume` is the in-memory volume, or a
    /// chunked source's volume before any chunk is read.
    pub(super) fn new(desc: ViewerDesc, volume: Arc<Volume>, what: Bricked) -> App {
        let hist = panel::histogram(&volume);
        let (pyramid, chunks_read) = match &what {
            Bricked::InMemory { pyramid, .. } => (Some(pyramid.clone()), None),
            Bricked::Chunked(_) => (None, Some(0)),
        };
        let panel = PanelState {
            tf: desc.tf_spec.clone(),
            file: String::new(),
            opacity: desc.opacity.map(|o| [o.lo, o.hi, o.max]),
            alpha_thres: desc.options.alpha_thres,
            method: desc.options.method,
            blend: desc.blend,
            slices: desc.slices,
            show_boxes: false,
            shade: false,
            alpha_curve: panel::alpha_curve(&desc.tf, volume.range()),
        };
        App {
            rebricker: Rebricker::start(what),
            pyramid,
            chunks_read,
            camera: ViewCamera::new(desc.orbit).in_frame(desc.frame),
            desc,
            volume,
            log: ValidationLog::default(),
            gpu: None,
            egui_ctx: egui::Context::default(),
            panel,
            hist,
            hud: Hud::default(),
            next_edit: 1,
            inflight: None,
            edits: Vec::new(),
            done_edits: Vec::new(),
            script: ScriptState::default(),
            screenshot: None,
            screenshots: Vec::new(),
            shot_counter: 0,
            quit: false,
            cursor: None,
            drag: None,
            modifiers: ModifiersState::empty(),
            last_present: None,
            frame_ms: Vec::new(),
            rebrick_frame_ms: Vec::new(),
            uploaded_since_apply: 0,
            fps_window: Vec::new(),
            error: None,
        }
    }

    fn fail(&mut self, event_loop: &ActiveEventLoop, e: ViewerError) {
        if self.error.is_none() {
            self.error = Some(e);
        }
        event_loop.exit();
    }

    /// Creates window, device, swapchain, scene and egui renderer.
    fn init(&mut self, event_loop: &ActiveEventLoop) -> Result<()> {
        let (w, h) = self.desc.size;
        let attrs = Window::default_attributes()
            .with_title(format!("sparsevol view: {}", self.desc.name))
            .with_inner_size(winit::dpi::PhysicalSize::new(w, h));
        let window = Arc::new(
            event_loop
                .create_window(attrs)
                .map_err(|e| ViewerError::Window(format!("creating the window: {e}")))?,
        );
        let host = Host::new(
            window.as_ref(),
            self.desc.validation,
            self.desc.device.as_deref(),
            self.log.clone(),
        )?;
        let egui_state = egui_winit::State::new(
            self.egui_ctx.clone(),
            egui::ViewportId::ROOT,
            window.as_ref(),
            Some(window.scale_factor() as f32),
            None,
            None,
        );
        let mut gpu = Gpu {
            window,
            format: vk::SurfaceFormatKHR::default(),
            swapchain: None,
            scene: None,
            egui_renderer: None,
            egui_state,
            pool: vk::CommandPool::null(),
            egui_pool: vk::CommandPool::null(),
            slots: Vec::new(),
            frame: 0,
            stale: true,
            present_mode: self.desc.present_mode,
            host,
        };
        let made = (|| -> Result<()> {
            gpu.format = pick_format(&gpu.host)?;
            let fif = self.desc.frames_in_flight.max(1);
            let blend = self.desc.blend;
            let mut scene = Scene::new(&gpu.host, self.volume.clone(), fif, blend)?;
            // The device's 3D image limit bounds the atlas extent.
            self.desc.options.pack.max_extent =
                self.desc.options.pack.max_extent.min(scene.max_extent());
            // The ghost margin is always on in the viewer: the shading checkbox then
            // toggles a push constant, with no re-packing or re-upload.
            self.desc.options.pack.margin = 1;
            // Bricked with the mode's relevance, as the re-bricking worker does.
            let relevance = crate::core::blend::relevance_colormap(
                &self.desc.tf,
                blend,
                self.desc.options.alpha_thres,
            );
            let first = match &self.pyramid {
                Some(pyramid) => crate::core::bricking::prepare(
                    &self.volume,
                    pyramid,
                    &relevance,
                    &self.desc.options,
                )
                .map_err(ViewerError::from),
                None => self.first_lazily(&mut scene),
            }
            .and_then(|p| scene.apply(p, &self.desc.tf, self.desc.options.pack, blend));
            if let Err(e) = first {
                scene.destroy();
                return Err(e);
            }
            gpu.scene = Some(scene);
            let d = &gpu.host.device;
            let info = vk::CommandPoolCreateInfo::default()
                .queue_family_index(gpu.host.queue_family)
                .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER);
            // SAFETY: valid device and family.
            gpu.pool = unsafe { d.create_command_pool(&info, None) }.vk("vkCreateCommandPool")?;
            // SAFETY: as above.
            gpu.egui_pool =
                unsafe { d.create_command_pool(&info, None) }.vk("vkCreateCommandPool")?;
            let alloc = vk::CommandBufferAllocateInfo::default()
                .command_pool(gpu.pool)
                .level(vk::CommandBufferLevel::PRIMARY)
                .command_buffer_count(fif);
            // SAFETY: our pool.
            let cbs =
                unsafe { d.allocate_command_buffers(&alloc) }.vk("vkAllocateCommandBuffers")?;
            for cb in cbs {
                // SAFETY: valid device.
                let fence = unsafe {
                    d.create_fence(
                        &vk::FenceCreateInfo::default().flags(vk::FenceCreateFlags::SIGNALED),
                        None,
                    )
                }
                .vk("vkCreateFence")?;
                // SAFETY: valid device.
                let acquired = match unsafe {
                    d.create_semaphore(&vk::SemaphoreCreateInfo::default(), None)
                } {
                    Ok(s) => s,
                    Err(e) => {
                        // SAFETY: just created, unused.
                        unsafe { d.destroy_fence(fence, None) };
                        return Err(ViewerError::Vulkan {
                            call: "vkCreateSemaphore",
                            result: e,
                        });
                    }
                };
                gpu.slots.push(Slot {
                    cb,
                    fence,
                    acquired,
                });
            }
            let allocator = gpu
                .host
                .allocator
                .clone()
                .ok_or_else(|| ViewerError::Unsupported("no allocator".into()))?;
            let r = egui_ash_renderer::Renderer::with_gpu_allocator(
                allocator,
                gpu.host.device.clone(),
                egui_ash_renderer::RenderMode::DynamicRendering(
                    egui_ash_renderer::DynamicRendering {
                        color_attachment_format: gpu.format.format,
                        depth_attachment_format: None,
                        stencil_attachment_format: None,
                    },
                ),
                egui_ash_renderer::Options {
                    in_flight_frames: fif as usize,
                    srgb_framebuffer: false,
                    ..Default::default()
                },
            )
            .map_err(|e| ViewerError::Egui(e.to_string()))?;
            gpu.egui_renderer = Some(r);
            Ok(())
        })();
        if let Err(e) = made {
            teardown(gpu);
            return Err(e);
        }
        self.gpu = Some(gpu);
        Ok(())
    }

    /// A chunked source's first brick set, waited for: the worker reads the chunks the
    /// start colormap needs; the scene then uploads from them and the panel's histogram
    /// is taken over them (chunks not read count at their fill value, the smallest
    /// sample of their cells).
    fn first_lazily(&mut self, scene: &mut Scene) -> Result<crate::core::bricking::Prepared> {
        self.rebricker.submit(Request {
            id: 0,
            tf: self.desc.tf.clone(),
            options: self.desc.options,
            blend: self.desc.blend,
        });
        let done = self
            .rebricker
            .wait_for(0)
            .ok_or_else(|| ViewerError::Window("the re-bricking worker ended".into()))?;
        self.take_volume(&done);
        scene.set_volume(self.volume.clone());
        self.hist = panel::histogram(&self.volume);
        Ok(done.prepared?)
    }

    /// Keeps the chunk-backed volume a brick set came with, if any: its bricks are
    /// uploaded from it.
    fn take_volume(&mut self, done: &Done) {
        if let Some(v) = &done.volume {
            self.volume = v.clone();
        }
        if self.chunks_read.is_some() {
            self.chunks_read = Some(done.chunks_read);
        }
    }

    /// Submits the panel state as a re-brick request.
    fn submit_edit(&mut self, command: String) -> Result<()> {
        let tf = super::resolve_tf(&self.desc, &self.volume, &self.panel)?;
        let mut options = self.desc.options;
        options.alpha_thres = self.panel.alpha_thres;
        options.method = self.panel.method;
        let id = self.next_edit;
        self.next_edit += 1;
        let blend = self.panel.blend;
        self.rebricker.submit(Request {
            id,
            tf,
            options,
            blend,
        });
        self.inflight = Some(id);
        self.edits.push(Edit {
            id,
            command,
            applied_at: Instant::now(),
            ready: None,
            handed_at: None,
        });
        Ok(())
    }

    /// Applies a finished brick set, if one came back.
    fn poll_rebrick(&mut self) -> Result<()> {
        let Some(done) = self.rebricker.poll() else {
            return Ok(());
        };
        self.take_volume(&done);
        let prepared = match done.prepared {
            Ok(p) => p,
            Err(e) => {
                // A bad edit (say, a colormap that hides everything) keeps the old set.
                self.hud.message = Some(format!("re-bricking failed: {e}"));
                if self.inflight == Some(done.id) {
                    self.inflight = None;
                }
                for ed in self
                    .edits
                    .iter_mut()
                    .filter(|e| e.id <= done.id && e.ready.is_none())
                {
                    ed.ready = Some(EditReport::failed(&ed.command, e.to_string()));
                }
                return Ok(());
            }
        };
        let t = prepared.timings;
        let bricks = prepared.tree.bricks.len();
        let gpu = self
            .gpu
            .as_mut()
            .ok_or_else(|| ViewerError::Window("no window".into()))?;
        let scene = gpu
            .scene
            .as_mut()
            .ok_or_else(|| ViewerError::Window("no scene".into()))?;
        scene.set_volume(self.volume.clone());
        scene.apply(prepared, &done.tf, done.options.pack, done.blend)?;
        self.panel.alpha_curve = panel::alpha_curve(&done.tf, self.volume.range());
        scene.take_uploaded();
        let handed = Instant::now();
        self.hud.message = None;
        self.hud.last_change = Some([t.relevance, t.cluster, t.pack, 0.0]);
        if self.inflight == Some(done.id) {
            self.inflight = None;
        }
        for ed in self
            .edits
            .iter_mut()
            .filter(|e| e.id <= done.id && e.ready.is_none())
        {
            ed.handed_at = Some(handed);
            ed.ready = Some(EditReport {
                command: ed.command.clone(),
                latency_ms: 0.0,
                rebrick_ms: done.wall_ms,
                relevance_ms: t.relevance,
                cluster_ms: t.cluster,
                pack_ms: t.pack,
                upload_ms: 0.0,
                upload_bytes: 0,
                bricks,
                coalesced_into: (ed.id != done.id).then_some(done.id),
                error: None,
            });
        }
        Ok(())
    }

    /// Carries out script commands until one has to wait for frames.
    fn step_script(&mut self, event_loop: &ActiveEventLoop) -> Result<()> {
        let Some((file, lines)) = self.desc.script.clone() else {
            return Ok(());
        };
        if self.script.wait_frames > 0 {
            return Ok(());
        }
        let err = |l: &Line, m: String| ViewerError::Script {
            file: file.clone(),
            line: l.number,
            message: m,
        };
        while let Some(l) = lines.get(self.script.next) {
            if let Some((w, h)) = self.script.want_size {
                if self.window_extent() == Some((w, h)) {
                    self.script.want_size = None;
                } else {
                    self.script.size_wait += 1;
                    if self.script.size_wait > 600 {
                        return Err(err(l, format!("the window never reached {w}x{h}")));
                    }
                    return Ok(());
                }
            }
            match &l.command {
                Command::Size(w, h) => {
                    if let Some(g) = &self.gpu {
                        let _ = g
                            .window
                            .request_inner_size(winit::dpi::PhysicalSize::new(*w, *h));
                    }
                    self.script.want_size = Some((*w, *h));
                    self.script.size_wait = 0;
                }
                Command::Camera(o) => {
                    self.camera.orbit = *o;
                    self.camera.pan = glam::Vec3::ZERO;
                }
                Command::Orbit(a, e) => self.camera.orbit_by(*a, *e),
                Command::Zoom(f) => self.camera.zoom(*f),
                Command::Tf(spec) => self.panel.tf = Some(spec.clone()),
                Command::Opacity(lo, hi, max) => self.panel.opacity = Some([*lo, *hi, *max]),
                Command::AlphaThres(a) => self.panel.alpha_thres = *a,
                Command::Method(m) => self.panel.method = *m,
                Command::Blend(b) => self.panel.blend = *b,
                Command::Slices(n) => self.panel.slices = *n,
                Command::Shade(on) => self.panel.shade = *on,
                Command::Wait(n) => {
                    self.script.wait_frames = *n;
                    self.script.next += 1;
                    return Ok(());
                }
                Command::Screenshot(p) => {
                    // The picture of the complete, newest brick set at the asked size.
                    let complete = self
                        .gpu
                        .as_ref()
                        .and_then(|g| g.scene.as_ref())
                        .is_some_and(|s| s.is_complete());
                    if self.inflight.is_some()
                        || self.edits.iter().any(|e| e.ready.is_some())
                        || !complete
                    {
                        return Ok(());
                    }
                    self.screenshot = Some(p.clone());
                    self.script.next += 1;
                    return Ok(());
                }
                Command::Quit => {
                    self.quit = true;
                    self.script.next = lines.len();
                    return Ok(());
                }
            }
            if l.command.is_edit() {
                self.submit_edit(l.text.clone())
                    .map_err(|e| err(l, e.to_string()))?;
            }
            self.script.next += 1;
        }
        if self.script.want_size.is_none()
            && self.screenshot.is_none()
            && self.inflight.is_none()
            && self.edits.iter().all(|e| e.ready.is_none())
        {
            // The session ends with its script.
            self.quit = true;
        }
        let _ = event_loop;
        Ok(())
    }

    fn window_extent(&self) -> Option<(u32, u32)> {
        let sc = self.gpu.as_ref()?.swapchain.as_ref()?;
        Some((sc.extent.width, sc.extent.height))
    }

    /// One frame: everything between two presents.
    fn frame(&mut self, event_loop: &ActiveEventLoop) -> Result<()> {
        self.step_script(event_loop)?;
        if self.rebricker.is_dead() {
            return Err(ViewerError::Unsupported(
                "the re-bricking thread stopped".into(),
            ));
        }
        let Some(gpu) = self.gpu.as_mut() else {
            return Ok(());
        };
        if gpu.stale {
            recreate(gpu)?;
        }
        let Some(sc) = gpu.swapchain.as_ref() else {
            // Minimised: nothing to draw into.
            std::thread::sleep(std::time::Duration::from_millis(10));
            return Ok(());
        };
        let (extent, sc_raw) = (sc.extent, sc.raw);
        let slot_i = gpu.frame % gpu.slots.len();
        let (cb, fence, acquired) = {
            let s = &gpu.slots[slot_i];
            (s.cb, s.fence, s.acquired)
        };
        let d = gpu.host.device.clone();
        let loader = sc.loader.clone();
        // SAFETY: our fence.
        unsafe { d.wait_for_fences(&[fence], true, u64::MAX) }.vk("vkWaitForFences")?;
        // A brick set finished while we waited goes into this very frame (an edit
        // then shows one frame after it was made, not two).
        self.poll_rebrick()?;
        let Some(gpu) = self.gpu.as_mut() else {
            return Ok(());
        };
        // SAFETY: our swapchain and an unsignalled semaphore (its last wait finished
        // with the fence above).
        let acquired_image =
            unsafe { loader.acquire_next_image(sc_raw, u64::MAX, acquired, vk::Fence::null()) };
        let image_index = match acquired_image {
            Ok((i, suboptimal)) => {
                if suboptimal {
                    gpu.stale = true;
                }
                i
            }
            Err(vk::Result::ERROR_OUT_OF_DATE_KHR) => {
                gpu.stale = true;
                return Ok(());
            }
            Err(e) => {
                return Err(ViewerError::Vulkan {
                    call: "vkAcquireNextImageKHR",
                    result: e,
                });
            }
        };

        // The panel.
        let raw_input = gpu.egui_state.take_egui_input(&gpu.window);
        let scene = gpu.scene.as_ref();
        if let (Some(s), Some(p)) = (scene, scene.and_then(|s| s.prepared())) {
            let cells = self.volume.cell_count().max(1) as f64;
            let covered = p.tree.covered_cells();
            self.hud.bricks = p.tree.bricks.len();
            self.hud.covered_percent = 100.0 * covered as f64 / cells;
            self.hud.atlas_mib = p.layout.bytes() as f64 / (1 << 20) as f64;
            self.hud.device_mib = s.device_memory_bytes() as f64 / (1 << 20) as f64;
        }
        self.hud.rebricking = self.inflight.is_some();
        self.hud.chunks_read = self.chunks_read;
        let bounds = self.volume.world_bounds();
        let aspect = extent.width as f32 / extent.height.max(1) as f32;
        let cam = self.camera.camera(bounds, aspect);
        let view_proj = cam.view_projection();
        let mut actions = Vec::new();
        let (panel_state, hist, hud, range) =
            (&mut self.panel, &self.hist, &self.hud, self.volume.range());
        let boxes = if panel_state.show_boxes {
            scene.and_then(|s| s.prepared()).map(|p| {
                p.tree
                    .bricks
                    .iter()
                    .take(20_000)
                    .map(|b| b.cells)
                    .collect::<Vec<_>>()
            })
        } else {
            None
        };
        let world_from_voxel = self.volume.world_from_voxel();
        let ppp = self.egui_ctx.pixels_per_point();
        let mut output = self.egui_ctx.run_ui(raw_input, |ui| {
            actions = panel::show(ui, panel_state, hist, range, hud);
            if let Some(b) = &boxes {
                draw_boxes(ui.ctx(), b, &world_from_voxel, view_proj, extent, ppp);
            }
        });
        // Taken apart at once: egui insists every delta is handled (or cleared).
        let mut textures = std::mem::take(&mut output.textures_delta);
        let tex_set: Vec<_> = textures.set.drain().collect();
        let tex_free: Vec<_> = textures.free.drain().collect();
        gpu.egui_state
            .handle_platform_output(&gpu.window, output.platform_output.clone());
        let primitives = self
            .egui_ctx
            .tessellate(output.shapes.clone(), output.pixels_per_point);
        let egui_r = gpu
            .egui_renderer
            .as_mut()
            .ok_or_else(|| ViewerError::Egui("no renderer".into()))?;
        for (id, deltas) in &tex_set {
            for delta in deltas {
                // Uploads and waits for the queue itself (rare: fonts, new glyphs).
                egui_r
                    .set_texture(gpu.host.queue, gpu.egui_pool, *id, delta)
                    .map_err(|e| ViewerError::Egui(e.to_string()))?;
            }
        }

        // The scene.
        let dragging = self.drag.is_some();
        let slices = slices_for(self.panel.slices, dragging);
        let scene = gpu
            .scene
            .as_mut()
            .ok_or_else(|| ViewerError::Window("no scene".into()))?;
        scene.set_shading(self.panel.shade)?;
        let complete = scene.set_camera(&cam, slices)?;
        let shot = self.screenshot.is_some();
        let swap_image = sc_images(gpu, image_index)?;
        let (swap_view, render_done) = {
            let sc = gpu
                .swapchain
                .as_ref()
                .ok_or_else(|| ViewerError::Window("no swapchain".into()))?;
            (
                sc.views[image_index as usize],
                sc.render_done[image_index as usize],
            )
        };
        // SAFETY: the fence was waited for: the command buffer is not pending.
        unsafe {
            d.reset_fences(&[fence]).vk("vkResetFences")?;
            d.reset_command_buffer(cb, vk::CommandBufferResetFlags::empty())
                .vk("vkResetCommandBuffer")?;
            d.begin_command_buffer(
                cb,
                &vk::CommandBufferBeginInfo::default()
                    .flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT),
            )
            .vk("vkBeginCommandBuffer")?;
        }
        let scene = gpu
            .scene
            .as_mut()
            .ok_or_else(|| ViewerError::Window("no scene".into()))?;
        // SAFETY: recording outside a pass; submitted below, in order; the image is
        // acquired and the submit waits for it at ALL_TRANSFER; set_camera came first.
        let recorded = unsafe {
            scene.record(
                cb,
                view_proj,
                self.desc.background,
                swap_image,
                extent,
                shot,
            )
        };
        let egui_r = gpu
            .egui_renderer
            .as_mut()
            .ok_or_else(|| ViewerError::Egui("no renderer".into()))?;
        let overlay = recorded.and_then(|signal| {
            // SAFETY: recording; the swap image was left in TRANSFER_DST by the blit.
            unsafe {
                record_overlay(
                    &d,
                    cb,
                    swap_image,
                    swap_view,
                    extent,
                    egui_r,
                    output.pixels_per_point,
                    &primitives,
                )
            }
            .map(|()| signal)
        });
        // SAFETY: recording; ended even after a failure so the buffer can be reset.
        let ended = unsafe { d.end_command_buffer(cb) }.vk("vkEndCommandBuffer");
        let signal = overlay?;
        ended?;
        let waits = [vk::SemaphoreSubmitInfo::default()
            .semaphore(acquired)
            .stage_mask(
                vk::PipelineStageFlags2::ALL_TRANSFER
                    | vk::PipelineStageFlags2::COLOR_ATTACHMENT_OUTPUT,
            )];
        let signals = [
            vk::SemaphoreSubmitInfo::default()
                .semaphore(render_done)
                .stage_mask(vk::PipelineStageFlags2::ALL_COMMANDS),
            signal.submit_info(),
        ];
        let cbs = [vk::CommandBufferSubmitInfo::default().command_buffer(cb)];
        let submit = vk::SubmitInfo2::default()
            .wait_semaphore_infos(&waits)
            .command_buffer_infos(&cbs)
            .signal_semaphore_infos(&signals);
        // SAFETY: fully recorded; the fence was reset above.
        let submitted =
            unsafe { d.queue_submit2(gpu.host.queue, &[submit], fence) }.vk("vkQueueSubmit2");
        if let Err(e) = submitted {
            if let Some(s) = gpu.scene.as_ref() {
                s.submit_failed(signal);
            }
            return Err(e);
        }
        let swapchains = [sc_raw];
        let indices = [image_index];
        let wait = [render_done];
        let present = vk::PresentInfoKHR::default()
            .wait_semaphores(&wait)
            .swapchains(&swapchains)
            .image_indices(&indices);
        // SAFETY: the image was acquired and rendered by the submission above.
        match unsafe { loader.queue_present(gpu.host.queue, &present) } {
            Ok(false) => {}
            Ok(true) | Err(vk::Result::ERROR_OUT_OF_DATE_KHR) => gpu.stale = true,
            Err(e) => {
                return Err(ViewerError::Vulkan {
                    call: "vkQueuePresentKHR",
                    result: e,
                });
            }
        }
        gpu.frame += 1;
        let now = Instant::now();
        if let Some(prev) = self.last_present {
            let ms = (now - prev).as_secs_f64() * 1e3;
            self.frame_ms.push(ms);
            if self.inflight.is_some() || !self.edits.is_empty() {
                self.rebrick_frame_ms.push(ms);
            }
            self.fps_window.push(ms);
            if self.fps_window.len() > 30 {
                self.fps_window.remove(0);
            }
            let mean = self.fps_window.iter().sum::<f64>() / self.fps_window.len() as f64;
            self.hud.frame_ms = mean;
            self.hud.fps = 1e3 / mean.max(1e-6);
        }
        self.last_present = Some(now);
        // Edits whose brick set this frame drew complete are on screen now.
        let uploaded = gpu.scene.as_mut().map_or(0, |s| s.take_uploaded());
        self.uploaded_since_apply += uploaded;
        let mut i = 0;
        while i < self.edits.len() {
            let failed = self.edits[i]
                .ready
                .as_ref()
                .is_some_and(|r| r.error.is_some());
            if self.edits[i].ready.is_some() && (complete || failed) {
                let e = self.edits.remove(i);
                let mut r = e
                    .ready
                    .unwrap_or_else(|| EditReport::failed(&e.command, "lost".into()));
                r.latency_ms = (now - e.applied_at).as_secs_f64() * 1e3;
                if let Some(h) = e.handed_at {
                    r.upload_ms = (now - h).as_secs_f64() * 1e3;
                    r.upload_bytes = self.uploaded_since_apply;
                    if let Some(lc) = self.hud.last_change.as_mut() {
                        lc[3] = r.upload_ms;
                    }
                }
                self.done_edits.push(r);
            } else {
                i += 1;
            }
        }
        if self.edits.is_empty() {
            self.uploaded_since_apply = 0;
        }
        if self.script.wait_frames > 0 {
            self.script.wait_frames -= 1;
        }
        for id in &tex_free {
            // SAFETY: waits for the device before freeing a texture a frame may use.
            let _ = unsafe { d.device_wait_idle() };
            let _ = egui_r.free_texture(*id);
        }
        if let Some(path) = self.screenshot.take() {
            // SAFETY: our fence; the copy was recorded in this frame.
            unsafe { d.wait_for_fences(&[fence], true, u64::MAX) }.vk("vkWaitForFences")?;
            let scene = gpu
                .scene
                .as_ref()
                .ok_or_else(|| ViewerError::Window("no scene".into()))?;
            let img = scene.read_screenshot()?;
            img.save_with_format(&path, image::ImageFormat::Png)
                .map_err(|e| ViewerError::Io {
                    path: path.display().to_string(),
                    source: std::io::Error::other(e),
                })?;
            self.screenshots.push((path, img.width(), img.height()));
        }
        for a in actions {
            match a {
                Action::Edit => self.submit_edit("panel".into())?,
                Action::View(v) => self.camera.axis_view(v),
                Action::Reset => self.camera.reset(),
                Action::Screenshot => self.key_screenshot(),
            }
        }
        Ok(())
    }

    fn key_screenshot(&mut self) {
        self.shot_counter += 1;
        self.screenshot = Some(PathBuf::from(format!(
            "sparsevol-view-{:03}.png",
            self.shot_counter
        )));
    }

    /// The report of the session so far.
    pub(super) fn report(&self) -> Report {
        let gpu = self.gpu.as_ref();
        let lat: Vec<f64> = self
            .done_edits
            .iter()
            .filter(|e| e.error.is_none())
            .map(|e| e.latency_ms)
            .collect();
        Report {
            device: gpu.map(|g| g.host.device_name.clone()).unwrap_or_default(),
            present_mode: gpu
                .and_then(|g| g.swapchain.as_ref())
                .map(|s| format!("{:?}", s.present_mode).to_lowercase())
                .unwrap_or_else(|| format!("{:?}", self.desc.present_mode).to_lowercase()),
            frames: self.frame_ms.len() as u64 + u64::from(self.last_present.is_some()),
            frame_ms: percentiles(&self.frame_ms),
            frame_ms_while_rebricking: percentiles(&self.rebrick_frame_ms),
            edits: self.done_edits.clone(),
            edit_latency_ms: percentiles(&lat),
            screenshots: self
                .screenshots
                .iter()
                .map(|(p, w, h)| super::report::Shot {
                    path: p.clone(),
                    width: *w,
                    height: *h,
                })
                .collect(),
            validation_messages: Vec::new(),
            chunks_read: self.chunks_read,
        }
    }

    /// Waits for the device and destroys everything the window made.
    pub(super) fn shutdown(&mut self) -> Vec<String> {
        if let Some(g) = self.gpu.take() {
            teardown(g);
        }
        self.log.take()
    }
}

/// The swapchain's image `i`.
fn sc_images(gpu: &Gpu, i: u32) -> Result<vk::Image> {
    gpu.swapchain
        .as_ref()
        .and_then(|s| s.images.get(i as usize).copied())
        .ok_or_else(|| ViewerError::Window("swapchain image out of range".into()))
}

/// Recreates swapchain and scene target for the window's current size.
fn recreate(gpu: &mut Gpu) -> Result<()> {
    // SAFETY: valid device; nothing else submits meanwhile.
    unsafe { gpu.host.device.device_wait_idle() }.vk("vkDeviceWaitIdle")?;
    let size = gpu.window.inner_size();
    let old = gpu.swapchain.take();
    gpu.swapchain = Swapchain::create(
        &gpu.host,
        gpu.format,
        (size.width, size.height),
        gpu.present_mode,
        old,
    )?;
    if let (Some(sc), Some(scene)) = (&gpu.swapchain, gpu.scene.as_mut()) {
        scene.resize(sc.extent.width, sc.extent.height)?;
    }
    gpu.stale = false;
    Ok(())
}

/// Destroys in reverse order of creation, after the device is idle.
fn teardown(mut gpu: Gpu) {
    // SAFETY: valid device.
    let _ = unsafe { gpu.host.device.device_wait_idle() };
    // egui's renderer frees its memory and objects on drop.
    drop(gpu.egui_renderer.take());
    if let Some(s) = gpu.scene.take() {
        s.destroy();
    }
    // SAFETY: ours, idle; null handles are no-ops.
    unsafe {
        for s in gpu.slots.drain(..) {
            gpu.host.device.destroy_semaphore(s.acquired, None);
            gpu.host.device.destroy_fence(s.fence, None);
        }
        gpu.host.device.destroy_command_pool(gpu.egui_pool, None);
        gpu.host.device.destroy_command_pool(gpu.pool, None);
    }
    if let Some(sc) = gpu.swapchain.take() {
        sc.destroy(&gpu.host);
    }
    gpu.host.destroy();
    drop(gpu.window);
}

/// Draws egui over the scene in the swapchain image and leaves it ready to present.
///
/// # Safety
/// `cb` is recording outside a pass; `image` is in `TRANSFER_DST_OPTIMAL` after a blit
/// recorded earlier in `cb`; `view` is its view.
#[allow(clippy::too_many_arguments)]
unsafe fn record_overlay(
    d: &ash::Device,
    cb: vk::CommandBuffer,
    image: vk::Image,
    view: vk::ImageView,
    extent: vk::Extent2D,
    egui_r: &mut egui_ash_renderer::Renderer<egui_ash_renderer::allocator::GpuAllocator>,
    ppp: f32,
    primitives: &[egui::ClippedPrimitive],
) -> Result<()> {
    let to_attachment = vk::ImageMemoryBarrier2::default()
        .src_stage_mask(vk::PipelineStageFlags2::BLIT)
        .src_access_mask(vk::AccessFlags2::TRANSFER_WRITE)
        .dst_stage_mask(vk::PipelineStageFlags2::COLOR_ATTACHMENT_OUTPUT)
        .dst_access_mask(
            vk::AccessFlags2::COLOR_ATTACHMENT_READ | vk::AccessFlags2::COLOR_ATTACHMENT_WRITE,
        )
        .old_layout(vk::ImageLayout::TRANSFER_DST_OPTIMAL)
        .new_layout(vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL)
        .image(image)
        .subresource_range(color_range());
    let b = [to_attachment];
    // SAFETY: the caller's contract.
    unsafe {
        d.cmd_pipeline_barrier2(cb, &vk::DependencyInfo::default().image_memory_barriers(&b))
    };
    let attachments = [vk::RenderingAttachmentInfo::default()
        .image_view(view)
        .image_layout(vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL)
        .load_op(vk::AttachmentLoadOp::LOAD)
        .store_op(vk::AttachmentStoreOp::STORE)];
    let info = vk::RenderingInfo::default()
        .render_area(vk::Rect2D {
            offset: vk::Offset2D { x: 0, y: 0 },
            extent,
        })
        .layer_count(1)
        .color_attachments(&attachments);
    // SAFETY: dynamic rendering into the swapchain image, in COLOR_ATTACHMENT_OPTIMAL.
    unsafe { d.cmd_begin_rendering(cb, &info) };
    let drawn = egui_r
        .cmd_draw(cb, extent, ppp, primitives)
        .map_err(|e| ViewerError::Egui(e.to_string()));
    // SAFETY: matches the begin above.
    unsafe { d.cmd_end_rendering(cb) };
    let to_present = vk::ImageMemoryBarrier2::default()
        .src_stage_mask(vk::PipelineStageFlags2::COLOR_ATTACHMENT_OUTPUT)
        .src_access_mask(vk::AccessFlags2::COLOR_ATTACHMENT_WRITE)
        .dst_stage_mask(vk::PipelineStageFlags2::NONE)
        .dst_access_mask(vk::AccessFlags2::NONE)
        .old_layout(vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL)
        .new_layout(vk::ImageLayout::PRESENT_SRC_KHR)
        .image(image)
        .subresource_range(color_range());
    let b = [to_present];
    // SAFETY: as above, after the pass.
    unsafe {
        d.cmd_pipeline_barrier2(cb, &vk::DependencyInfo::default().image_memory_barriers(&b))
    };
    drawn
}

/// The brick boxes as lines on egui's background layer (over the scene, under the
/// panel); not part of screenshots.
fn draw_boxes(
    ctx: &egui::Context,
    boxes: &[crate::core::CellBox],
    world_from_voxel: &glam::DMat4,
    view_proj: glam::Mat4,
    extent: vk::Extent2D,
    ppp: f32,
) {
    let painter = ctx.layer_painter(egui::LayerId::background());
    let stroke = egui::Stroke::new(
        1.0,
        egui::Color32::from_rgba_unmultiplied(80, 200, 255, 110),
    );
    let (w, h) = (extent.width as f32 / ppp, extent.height as f32 / ppp);
    for b in boxes {
        let lo = glam::Vec3::from(b.lo.map(|x| x as f32));
        let hi = glam::Vec3::from(b.hi.map(|x| x as f32));
        let corner = |i: usize| {
            let p = glam::Vec3::new(
                if i & 1 == 0 { lo.x } else { hi.x },
                if i & 2 == 0 { lo.y } else { hi.y },
                if i & 4 == 0 { lo.z } else { hi.z },
            );
            // Boxes are in voxel space; the corners go to world through the affine.
            let p = crate::core::world::world_point(world_from_voxel, p);
            let c = view_proj * p.extend(1.0);
            (c.w > 1e-6)
                .then(|| egui::pos2((c.x / c.w * 0.5 + 0.5) * w, (c.y / c.w * 0.5 + 0.5) * h))
        };
        let pts: Vec<_> = (0..8).map(corner).collect();
        for (a, bb) in [
            (0, 1),
            (2, 3),
            (4, 5),
            (6, 7),
            (0, 2),
            (1, 3),
            (4, 6),
            (5, 7),
            (0, 4),
            (1, 5),
            (2, 6),
            (3, 7),
        ] {
            if let (Some(p), Some(q)) = (pts[a], pts[bb]) {
                painter.line_segment([p, q], stroke);
            }
        }
    }
}

impl ApplicationHandler for App {
    fn resumed(&mut self, event_loop: &ActiveEventLoop) {
        if self.gpu.is_some() {
            return;
        }
        event_loop.set_control_flow(ControlFlow::Poll);
        if let Err(e) = self.init(event_loop) {
            self.fail(event_loop, e);
        }
    }

    fn window_event(&mut self, event_loop: &ActiveEventLoop, _id: WindowId, event: WindowEvent) {
        let Some(gpu) = self.gpu.as_mut() else {
            return;
        };
        let consumed = gpu.egui_state.on_window_event(&gpu.window, &event).consumed;
        match event {
            WindowEvent::CloseRequested => self.quit = true,
            WindowEvent::Resized(_) | WindowEvent::ScaleFactorChanged { .. } => gpu.stale = true,
            WindowEvent::ModifiersChanged(m) => self.modifiers = m.state(),
            WindowEvent::KeyboardInput { event, .. }
                if event.state == ElementState::Pressed && !consumed =>
            {
                match event.logical_key.as_ref() {
                    Key::Character("r") | Key::Character("R") => self.camera.reset(),
                    Key::Character("s") | Key::Character("S") => self.key_screenshot(),
                    Key::Character("b") | Key::Character("B") => {
                        self.panel.blend = panel::next_blend(self.panel.blend);
                        if let Err(e) = self.submit_edit(format!("key b: {}", self.panel.blend)) {
                            self.hud.message = Some(e.to_string());
                        }
                    }
                    Key::Named(NamedKey::Escape) => self.quit = true,
                    _ => {}
                }
            }
            WindowEvent::MouseInput { state, button, .. } => match state {
                ElementState::Pressed
                    if self.drag.is_none() && !self.egui_ctx.is_pointer_over_egui() =>
                {
                    let pan = button == MouseButton::Middle
                        || (button == MouseButton::Left && self.modifiers.shift_key());
                    self.drag = Some(if pan { MouseButton::Middle } else { button });
                }
                ElementState::Released => self.drag = None,
                _ => {}
            },
            WindowEvent::CursorMoved { position, .. } => {
                let p = (position.x, position.y);
                if let (Some(prev), Some(b)) = (self.cursor, self.drag) {
                    let (dx, dy) = ((p.0 - prev.0) as f32, (p.1 - prev.1) as f32);
                    match b {
                        MouseButton::Left => self.camera.drag_orbit(dx, dy),
                        MouseButton::Middle => {
                            let h = gpu.window.inner_size().height as f32;
                            self.camera.drag_pan(dx, dy, h, self.volume.world_bounds());
                        }
                        _ => {}
                    }
                }
                self.cursor = Some(p);
            }
            WindowEvent::MouseWheel { delta, .. } if !consumed => {
                let steps = match delta {
                    MouseScrollDelta::LineDelta(_, y) => y,
                    MouseScrollDelta::PixelDelta(p) => p.y as f32 / 40.0,
                };
                self.camera.zoom(0.9f32.powf(steps));
            }
            WindowEvent::RedrawRequested => {
                if let Err(e) = self.frame(event_loop) {
                    self.fail(event_loop, e);
                }
            }
            _ => {}
        }
        if self.quit {
            event_loop.exit();
        }
    }

    fn about_to_wait(&mut self, _event_loop: &ActiveEventLoop) {
        if let Some(g) = &self.gpu {
            g.window.request_redraw();
        }
    }
}
