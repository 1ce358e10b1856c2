//! The egui side panel: colormap presets, the opacity window `lo:hi:max` as handles over
//! a log-count histogram of the volume, a colormap file, alpha-thres, method, blend mode, slices,
//! brick boxes, named views, and the HUD line. It only edits a [`PanelState`] and
//! returns [`Action`]s; the frame loop carries them out.

use crate::core::bricking::Method;
use crate::core::io::colormap::PRESETS;
use crate::core::{Blend, Volume};

use super::camera::AxisView;

/// Bins of the histogram.
pub const BINS: usize = 128;

/// Log-count histogram of a volume's values over its range (`ln(1 + count)` per bin).
/// Large volumes are sampled with a stride (at most ~4 M samples).
pub fn histogram(volume: &Volume) -> Vec<f32> {
    let (lo, hi) = volume.range();
    let [nx, ny, nz] = volume.dims();
    let total = nx * ny * nz;
    let stride = (total / 4_000_000).max(1);
    let mut counts = vec![0u64; BINS];
    let scale = if hi > lo {
        BINS as f32 / (hi - lo)
    } else {
        0.0
    };
    let mut i = 0;
    while i < total {
        let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
        let v = volume.value(x, y, z);
        let b = (((v - lo) * scale) as usize).min(BINS - 1);
        counts[b] += 1;
        i += stride;
    }
    counts.iter().map(|&c| (1.0 + c as f32).ln()).collect()
}

/// What the panel edits.
#[derive(Clone, Debug, PartialEq)]
pub struct PanelState {
    /// Preset name or file path (as `--tf`); `None`: the data set's own colormap.
    pub tf: Option<String>,
    /// The colormap file field (loaded with its button).
    pub file: String,
    /// Opacity window in data units; `None` until one is set.
    pub opacity: Option<[f32; 3]>,
    pub alpha_thres: f32,
    pub method: Method,
    /// Composite, MIP or minIP (a change re-bricks: the relevance depends on it).
    pub blend: Blend,
    pub slices: u32,
    pub show_boxes: bool,
    /// Headlight shading (default coefficients; a push constant, no re-upload).
    pub shade: bool,
    /// Opacity of the colormap in use at [`BINS`] points over the data range: drawn
    /// over the histogram until an opacity window is set (the data set's own map).
    pub alpha_curve: Vec<f32>,
}

/// The opacity of `tf` at [`BINS`] points over `range` (for [`PanelState::alpha_curve`]).
pub fn alpha_curve(tf: &crate::core::TransferFunction, range: (f32, f32)) -> Vec<f32> {
    (0..BINS)
        .map(|i| {
            let v = range.0 + (i as f32 + 0.5) / BINS as f32 * (range.1 - range.0);
            tf.lookup(v)[3].clamp(0.0, 1.0)
        })
        .collect()
}

/// The blend modes in the order the `B` key steps through them.
pub const BLENDS: [(Blend, &str); 3] = [
    (Blend::Composite, "composite"),
    (Blend::Mip, "mip"),
    (Blend::Minip, "minip"),
];

/// The mode after `b` (the `B` key): composite → mip → minip → composite.
pub fn next_blend(b: Blend) -> Blend {
    let i = BLENDS.iter().position(|(m, _)| *m == b).unwrap_or(0);
    BLENDS[(i + 1) % BLENDS.len()].0
}

/// What the user asked for this frame.
#[derive(Clone, Debug, PartialEq)]
pub enum Action {
    /// Colormap or bricking changed: re-brick with the panel state.
    Edit,
    View(AxisView),
    Reset,
    Screenshot,
}

/// The HUD's numbers.
#[derive(Clone, Debug, Default)]
pub struct Hud {
    pub fps: f64,
    pub frame_ms: f64,
    pub bricks: usize,
    pub covered_percent: f64,
    pub atlas_mib: f64,
    pub device_mib: f64,
    /// relevance, clustering, packing, upload ms of the last change.
    pub last_change: Option<[f64; 4]>,
    pub rebricking: bool,
    pub message: Option<String>,
    /// Chunks read so far from a chunked source (`None` in memory).
    pub chunks_read: Option<u64>,
}

impl Hud {
    /// The one HUD line.
    pub fn line(&self) -> String {
        let mut s = format!(
            "{:.0} fps  {:.1} ms  {} bricks  {:.2} % covered  atlas {:.1} MiB  device {:.1} MiB",
            self.fps,
            self.frame_ms,
            self.bricks,
            self.covered_percent,
            self.atlas_mib,
            self.device_mib
        );
        if let Some([r, c, p, u]) = self.last_change {
            s += &format!(
                "  last change: relevance {r:.1} + clustering {c:.1} + packing {p:.1} + upload {u:.1} ms"
            );
        }
        if let Some(n) = self.chunks_read {
            s += &format!("  {n} chunks read");
        }
        if self.rebricking {
            s += "  (re-bricking...)";
        }
        s
    }
}

/// Draws the panel into `ui`'s context; returns the actions.
pub fn show(
    ctx_ui: &mut egui::Ui,
    state: &mut PanelState,
    hist: &[f32],
    range: (f32, f32),
    hud: &Hud,
) -> Vec<Action> {
    let mut actions = Vec::new();
    egui::Panel::left("sparsevol panel")
        .resizable(false)
        .exact_size(260.0)
        .show(ctx_ui, |ui| {
            ui.heading("sparsevol");
            ui.label("Colormap");
            let current = state.tf.clone().unwrap_or_else(|| "(data set)".into());
            egui::ComboBox::from_id_salt("preset")
                .selected_text(current)
                .show_ui(ui, |ui| {
                    for p in PRESETS {
                        if ui
                            .selectable_label(state.tf.as_deref() == Some(p), *p)
                            .clicked()
                        {
                            state.tf = Some(p.to_string());
                            actions.push(Action::Edit);
                        }
                    }
                });
            ui.horizontal(|ui| {
                ui.add(egui::TextEdit::singleline(&mut state.file).desired_width(170.0));
                if ui.button("Load").clicked() && !state.file.trim().is_empty() {
                    state.tf = Some(state.file.trim().to_string());
                    actions.push(Action::Edit);
                }
            });
            ui.separator();
            ui.label("Opacity window (drag the handles)");
            if opacity_editor(ui, state, hist, range) {
                actions.push(Action::Edit);
            }
            if let Some([lo, hi, max]) = state.opacity {
                ui.monospace(format!("{lo:.3}:{hi:.3}:{max:.2}"));
            }
            ui.separator();
            if ui
                .add(egui::Slider::new(&mut state.alpha_thres, 0.0..=0.5).text("alpha-thres"))
                .changed()
            {
                actions.push(Action::Edit);
            }
            ui.horizontal(|ui| {
                for (m, name) in [(Method::Amr, "amr"), (Method::Octree, "octree"), (Method::Full, "full")] {
                    if ui.radio_value(&mut state.method, m, name).changed() {
                        actions.push(Action::Edit);
                    }
                }
            });
            ui.horizontal(|ui| {
                ui.label("blend (B)");
                for (b, name) in BLENDS {
                    if ui.radio_value(&mut state.blend, b, name).changed() {
                        actions.push(Action::Edit);
                    }
                }
            });
            ui.add(egui::Slider::new(&mut state.slices, 16..=4000).text("slices"));
            ui.checkbox(&mut state.show_boxes, "brick boxes");
            ui.checkbox(&mut state.shade, "shade (headlight)");
            ui.separator();
            ui.horizontal_wrapped(|ui| {
                for (v, name) in AxisView::ALL {
                    if ui.button(name).clicked() {
                        actions.push(Action::View(v));
                    }
                }
                if ui.button("Reset (R)").clicked() {
                    actions.push(Action::Reset);
                }
                if ui.button("Screenshot (S)").clicked() {
                    actions.push(Action::Screenshot);
                }
            });
            ui.separator();
            ui.label(egui::RichText::new(hud.line()).small().monospace());
            if let Some(m) = &hud.message {
                ui.colored_label(egui::Color32::LIGHT_RED, m);
            }
            ui.separator();
            ui.small("left drag: orbit · middle / shift+left: pan · wheel: zoom · R: reset · S: screenshot · B: blend composite/mip/minip");
        });
    actions.dedup();
    actions
}

/// The histogram with the opacity ramp and three handles: lo and hi (drag sideways),
/// max (drag up/down on the top-right handle). True when the window changed.
fn opacity_editor(
    ui: &mut egui::Ui,
    state: &mut PanelState,
    hist: &[f32],
    range: (f32, f32),
) -> bool {
    use egui::{Color32, Pos2, Rect, Sense, Stroke, vec2};
    let (lo_r, hi_r) = range;
    let span = (hi_r - lo_r).max(f32::MIN_POSITIVE);
    let [mut lo, mut hi, mut max] = state.opacity.unwrap_or([lo_r + 0.25 * span, hi_r, 0.6]);
    let (rect, _) = ui.allocate_exact_size(vec2(ui.available_width(), 90.0), Sense::hover());
    let painter = ui.painter_at(rect);
    painter.rect_filled(rect, 2.0, Color32::from_gray(20));
    let top = hist.iter().copied().fold(0.0f32, f32::max).max(1e-6);
    let bw = rect.width() / hist.len().max(1) as f32;
    for (i, &h) in hist.iter().enumerate() {
        let x = rect.left() + i as f32 * bw;
        let y = rect.bottom() - h / top * rect.height();
        painter.rect_filled(
            Rect::from_min_max(Pos2::new(x, y), Pos2::new(x + bw, rect.bottom())),
            0.0,
            Color32::from_gray(90),
        );
    }
    let to_x = |v: f32| rect.left() + (v - lo_r) / span * rect.width();
    let to_v = |x: f32| lo_r + (x - rect.left()) / rect.width() * span;
    let to_y = |a: f32| rect.bottom() - a * rect.height();
    let ramp: Vec<Pos2> = if state.opacity.is_none() && !state.alpha_curve.is_empty() {
        let n = state.alpha_curve.len() as f32;
        state
            .alpha_curve
            .iter()
            .enumerate()
            .map(|(i, &a)| Pos2::new(rect.left() + (i as f32 + 0.5) / n * rect.width(), to_y(a)))
            .collect()
    } else {
        vec![
            Pos2::new(rect.left(), rect.bottom()),
            Pos2::new(to_x(lo), rect.bottom()),
            Pos2::new(to_x(hi), to_y(max)),
            Pos2::new(rect.right(), to_y(max)),
        ]
    };
    painter.add(egui::Shape::line(
        ramp,
        Stroke::new(2.0, Color32::from_rgb(255, 200, 60)),
    ));
    let mut changed = false;
    let handle = |ui: &mut egui::Ui, id: &str, center: Pos2| {
        let r = Rect::from_center_size(center, vec2(12.0, 12.0));
        let resp = ui.interact(r, ui.id().with(id), Sense::drag());
        let c = if resp.hovered() || resp.dragged() {
            Color32::WHITE
        } else {
            Color32::from_rgb(255, 200, 60)
        };
        ui.painter().circle_filled(center, 5.0, c);
        resp
    };
    let r_lo = handle(ui, "lo", Pos2::new(to_x(lo), rect.bottom() - 6.0));
    if r_lo.dragged() {
        lo = to_v(to_x(lo) + r_lo.drag_delta().x).clamp(lo_r, hi);
        changed = true;
    }
    let r_hi = handle(ui, "hi", Pos2::new(to_x(hi), to_y(max)));
    if r_hi.dragged() {
        hi = to_v(to_x(hi) + r_hi.drag_delta().x).clamp(lo, hi_r);
        max = (max - r_hi.drag_delta().y / rect.height()).clamp(0.0, 1.0);
        changed = true;
    }
    if changed || state.opacity.is_some() {
        state.opacity = Some([lo, hi, max]);
    }
    changed
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::volume::VoxelData;

    #[test]
    fn the_hud_counts_chunks_for_chunked_sources_only() {
        let mut hud = Hud::default();
        assert!(!hud.line().contains("chunks"), "{}", hud.line());
        hud.chunks_read = Some(343);
        assert!(hud.line().contains("343 chunks read"), "{}", hud.line());
    }

    #[test]
    fn histogram_counts_every_sample_in_log() {
        // Six zeros in the first bin, two 255s in the last.
        let data = vec![0, 0, 0, 255, 0, 0, 0, 255];
        let v = Volume::new([2, 2, 2], [1.0; 3], VoxelData::U8(data)).unwrap();
        let h = histogram(&v);
        assert_eq!(h.len(), BINS);
        assert!((h[0] - 7f32.ln()).abs() < 1e-6);
        assert!((h[BINS - 1] - 3f32.ln()).abs() < 1e-6);
        assert!(h[1..BINS - 1].iter().all(|&x| x == 0.0));
    }
}
