//! One-dimensional integrators of the emission–absorption integral along a ray.
//!
//! Both integrators are pure functions of an integrand closure `f(s) -> Sample` and a
//! list of spans `[a, b]` (front to back; the gaps between spans are empty space with
//! no emission and no absorption). They compute, per colour channel,
//!
//! ```text
//! I = ∫ q(s) · exp(−∫₀ˢ κ) ds          T = exp(−∫ κ)
//! ```
//!
//! and count every call of `f` (one trilinear interpolation plus one colormap lookup
//! when `f` samples a volume). Every node value is computed once: the adaptive
//! integrator keeps the three node samples of each interval and only evaluates the two
//! new quarter points of an interval it bisects.
//!
//! The opacity is integrated as a fourth channel with emission `κ`, because
//! `1 − T = ∫ κ(s) exp(−∫₀ˢ κ) ds`; the adaptive error control therefore watches the
//! coverage (what shows the background) as well as the colour.

/// The integrand at one point: emission per unit length (premultiplied colour) and
/// absorption per unit length.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sample {
    /// Emitted colour per unit length, `rgb · κ` for a colormap sample.
    pub q: [f64; 3],
    /// Absorption per unit length.
    pub kappa: f64,
}

impl Sample {
    /// A sample from emission and absorption.
    pub fn new(q: [f64; 3], kappa: f64) -> Self {
        Sample { q, kappa }
    }

    /// Emission of channel `c` (0..3 colour, 3 the opacity channel whose emission is `κ`).
    #[inline]
    fn channel(&self, c: usize) -> f64 {
        if c < 3 { self.q[c] } else { self.kappa }
    }
}

/// The result of integrating one ray.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Integral {
    /// Accumulated premultiplied colour, front to back.
    pub color: [f64; 3],
    /// Remaining transparency `exp(−∫κ)` (what the background is weighted by).
    pub transparency: f64,
    /// Calls of the integrand.
    pub evaluations: u32,
    /// Refinement passes run after the initial discretisation (0 for standard mode).
    pub passes: u32,
    /// True when the ray stopped early because the transparency fell below the
    /// threshold.
    pub terminated: bool,
}

/// Parameters of the standard integrator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StandardParams {
    /// Step length in the units of `s`.
    pub step: f64,
    /// Early ray termination once the accumulated transparency falls below this
    /// (0 disables it).
    pub min_transparency: f64,
}

/// Uniform steps with the trapezoid rule and early ray termination.
///
/// Each span `[a, b]` is cut into `⌈(b − a)/step⌉` equal steps of length `h ≤ step`.
/// A step contributes `h/2 · (q_l + q_r·e^(−h/2·(κ_l + κ_r)))` weighted by the
/// transparency in front of it; the transparency of the step is `e^(−h/2·(κ_l + κ_r))`.
/// This is the trapezoid rule for the emission and for the optical depth, second order
/// in `h`.
pub fn standard(
    spans: &[(f64, f64)],
    params: &StandardParams,
    mut f: impl FnMut(f64) -> Sample,
) -> Integral {
    let mut out = Integral {
        transparency: 1.0,
        ..Integral::default()
    };
    let step = params.step.max(f64::MIN_POSITIVE);
    'spans: for &(a, b) in spans {
        let len = b - a;
        if len.is_nan() || len <= 0.0 {
            continue;
        }
        let n = ((len / step).ceil() as u64).max(1);
        let h = len / n as f64;
        let mut prev = f(a);
        out.evaluations += 1;
        for i in 1..=n {
            let s = if i == n { b } else { a + i as f64 * h };
            let cur = f(s);
            out.evaluations += 1;
            let seg = (-0.5 * h * (prev.kappa + cur.kappa)).exp();
            for c in 0..3 {
                out.color[c] += out.transparency * 0.5 * h * (prev.q[c] + cur.q[c] * seg);
            }
            out.transparency *= seg;
            if out.transparency < params.min_transparency {
                out.terminated = true;
                break 'spans;
            }
            prev = cur;
        }
    }
    out
}

/// Trapezoid (on the two halves) and Simpson estimates of one interval, SPEC §9.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rules {
    /// `T(I)` per channel (rgb, opacity).
    pub trapezoid: [f64; 4],
    /// `S(I)` per channel (rgb, opacity).
    pub simpson: [f64; 4],
    /// Transparency of the interval, `e^(−h/6·(κ_l + 4κ_m + κ_r))` (Simpson's optical
    /// depth, the one `S(I)` uses for its far node).
    pub transparency: f64,
}

impl Rules {
    /// `|T(I) − S(I)|`, the largest over the four channels (not yet weighted).
    pub fn difference(&self) -> f64 {
        (0..4)
            .map(|c| (self.trapezoid[c] - self.simpson[c]).abs())
            .fold(0.0, f64::max)
    }
}

/// `T(I)` and `S(I)` for an interval of length `h` with node samples `l`, `m`, `r`:
///
/// ```text
/// T(I) = h/4 · ( q_l + 2 q_m e^(−h/4 (κ_l + κ_m)) + q_r e^(−h/4 (κ_l + 2κ_m + κ_r)) )
/// S(I) = h/6 · ( q_l + 4 q_m e^(−h/4 (κ_l + κ_m)) + q_r e^(−h/6 (κ_l + 4κ_m + κ_r)) )
/// ```
pub fn rules(h: f64, l: &Sample, m: &Sample, r: &Sample) -> Rules {
    let e_mid = (-0.25 * h * (l.kappa + m.kappa)).exp();
    let e_trap = (-0.25 * h * (l.kappa + 2.0 * m.kappa + r.kappa)).exp();
    let e_simp = (-h / 6.0 * (l.kappa + 4.0 * m.kappa + r.kappa)).exp();
    let mut trapezoid = [0.0; 4];
    let mut simpson = [0.0; 4];
    for c in 0..4 {
        let (ql, qm, qr) = (l.channel(c), m.channel(c), r.channel(c));
        trapezoid[c] = 0.25 * h * (ql + 2.0 * qm * e_mid + qr * e_trap);
        simpson[c] = h / 6.0 * (ql + 4.0 * qm * e_mid + qr * e_simp);
    }
    Rules {
        trapezoid,
        simpson,
        transparency: e_simp,
    }
}

/// Parameters of the adaptive integrator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdaptiveParams {
    /// Length of the intervals of the initial discretisation (each interval has three
    /// nodes: ends and midpoint), in the units of `s`.
    pub initial_step: f64,
    /// Relative tolerance: stop when `e_glob ≤ ctol·|S(G)|`.
    pub ctol: f64,
    /// Early ray termination: initial intervals are only generated while the
    /// accumulated transparency is at least this (0 disables it). When refinement raises
    /// the transparency again, generation resumes where it stopped.
    pub min_transparency: f64,
    /// Most bisections of one initial interval.
    pub max_depth: u8,
    /// Most intervals per ray; a pass that would exceed it is not run.
    pub max_intervals: usize,
}

impl Default for AdaptiveParams {
    fn default() -> Self {
        AdaptiveParams {
            initial_step: 1.0,
            ctol: 1e-2,
            min_transparency: 1e-2,
            max_depth: 12,
            max_intervals: 1 << 14,
        }
    }
}

/// One interval of the adaptive discretisation with its node samples and estimates.
#[derive(Clone, Copy, Debug)]
struct Seg {
    sl: f64,
    h: f64,
    l: Sample,
    m: Sample,
    r: Sample,
    rules: Rules,
    /// `|T − S|`, unweighted.
    diff: f64,
    /// Weighted local error of the last traversal.
    e_loc: f64,
    /// Weighted local error of the parent when it was bisected; `None` for initial
    /// intervals.
    parent_e_loc: Option<f64>,
    depth: u8,
}

impl Seg {
    fn new(sl: f64, h: f64, l: Sample, m: Sample, r: Sample, parent: Option<(f64, u8)>) -> Self {
        let rules = rules(h, &l, &m, &r);
        Seg {
            sl,
            h,
            l,
            m,
            r,
            diff: rules.difference(),
            rules,
            e_loc: 0.0,
            parent_e_loc: parent.map(|p| p.0),
            depth: parent.map_or(0, |p| p.1),
        }
    }
}

/// What one pass of the adaptive integrator did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PassInfo {
    /// Intervals after the pass.
    pub intervals: u32,
    /// Intervals bisected in this pass (0 for the initial discretisation).
    pub refined: u32,
    /// Initial intervals generated in this pass (all of them in pass 0; later only when
    /// early termination had stopped generation and the transparency rose again).
    pub generated: u32,
    /// Integrand calls in this pass.
    pub evaluations: u32,
}

/// Reusable storage of the adaptive integrator (one per thread), so that rendering does
/// not allocate per ray. After a call it holds the final discretisation of that ray.
#[derive(Clone, Debug, Default)]
pub struct Workspace {
    /// Every interval of the current discretisation, in no particular order: a bisected
    /// interval's slot is reused for its left half, the right half is appended.
    segs: Vec<Seg>,
    /// Indices into `segs`, front to back (moving 4-byte indices per pass, not
    /// intervals).
    order: Vec<u32>,
    next: Vec<u32>,
    passes: Vec<PassInfo>,
}

impl Workspace {
    /// An empty workspace.
    pub fn new() -> Self {
        Self::default()
    }

    /// The final intervals `(s_l, s_r, depth)` of the last integrated ray, front to back.
    pub fn intervals(&self) -> impl Iterator<Item = (f64, f64, u8)> + '_ {
        self.order.iter().map(|&i| {
            let s = &self.segs[i as usize];
            (s.sl, s.sl + s.h, s.depth)
        })
    }

    /// Per-pass statistics of the last integrated ray (pass 0 is the initial
    /// discretisation).
    pub fn passes(&self) -> &[PassInfo] {
        &self.passes
    }
}

/// Where generation of initial intervals stands: span index, interval index in it.
struct Generator<'a> {
    spans: &'a [(f64, f64)],
    step: f64,
    span: usize,
    index: u64,
    /// Intervals of the current span and their length.
    n: u64,
    h: f64,
}

impl<'a> Generator<'a> {
    fn new(spans: &'a [(f64, f64)], step: f64) -> Self {
        let mut g = Generator {
            spans,
            step,
            span: 0,
            index: 0,
            n: 0,
            h: 0.0,
        };
        g.enter_span();
        g
    }

    /// Skips empty spans and sets up the current one.
    fn enter_span(&mut self) {
        while self.span < self.spans.len() {
            let (a, b) = self.spans[self.span];
            let len = b - a;
            if len > 0.0 {
                self.n = ((len / self.step).ceil() as u64).max(1);
                self.h = len / self.n as f64;
                self.index = 0;
                return;
            }
            self.span += 1;
        }
    }

    fn done(&self) -> bool {
        self.span >= self.spans.len()
    }

    /// The next initial interval `(s_l, s_r, first_of_span)`.
    fn next(&mut self) -> Option<(f64, f64, bool)> {
        if self.done() {
            return None;
        }
        let (a, b) = self.spans[self.span];
        let i = self.index;
        let sl = a + i as f64 * self.h;
        let sr = if i + 1 == self.n {
            b
        } else {
            a + (i + 1) as f64 * self.h
        };
        self.index += 1;
        if self.index == self.n {
            self.span += 1;
            self.enter_span();
        }
        Some((sl, sr, i == 0))
    }
}

/// Error-controlled adaptive integration (SPEC §9).
///
/// The initial discretisation cuts each span into intervals of length
/// `≤ initial_step`. Each pass traverses the intervals front to back, accumulating
/// `S(G) = Σ (∏_{k<i} T_k) S(I_i)` and the weighted local errors
/// `e_loc(I_i) = (∏_{k<i} T_k)·|T(I_i) − S(I_i)|` (largest over the channels), with
/// `e_extr(I) = e_loc(I)²/e_loc(P(I))` (`= e_loc(I)` for initial intervals) and
/// `m_extr = max e_extr`. One deviation from the letter of SPEC §9: where bisection made
/// the error grow (`e_loc(I) > e_loc(P(I))`, typical when a coarse interval straddled a
/// narrow peak its nodes barely saw) we use `e_extr = e_loc`; the plain formula would
/// give `e_extr > e_loc`, so the interval that most needs refinement would exclude
/// itself, and a pass could refine only harmless intervals and then stop on a small
/// `e_glob` (a narrow Gaussian came out 36 % wrong at `ctol = 10⁻²` before this). It stops when `e_glob = |S(P(G)) − S(G)| ≤ ctol·|S(G)|`
/// (channel-wise largest; never after the initial pass alone), when no interval has
/// `e_loc ≥ m_extr` (and `e_loc > 0`, so that error-free empty intervals are left
/// alone), when every such interval is at `max_depth`, or when the bisections would
/// exceed `max_intervals`. Otherwise it bisects every interval with `e_loc ≥ m_extr`,
/// evaluating only the two new quarter points of each.
pub fn adaptive(
    ws: &mut Workspace,
    spans: &[(f64, f64)],
    params: &AdaptiveParams,
    mut f: impl FnMut(f64) -> Sample,
) -> Integral {
    ws.segs.clear();
    ws.order.clear();
    ws.passes.clear();
    let mut evaluations = 0u32;
    let mut eval = |s: f64, count: &mut u32| {
        *count += 1;
        f(s)
    };
    let mut generator = Generator::new(spans, params.initial_step.max(f64::MIN_POSITIVE));
    // The right node of the last generated interval, reused when the next one starts
    // where it ended (same span).
    let mut last_right: Option<Sample> = None;
    let mut s_prev: Option<[f64; 4]> = None;
    let mut pass_info = PassInfo::default();
    let mut passes = 0u32;
    loop {
        // Traverse front to back.
        let mut acc_t = 1.0f64;
        let mut total = [0.0f64; 4];
        let mut m_extr = 0.0f64;
        let visit = |seg: &mut Seg, acc_t: &mut f64, total: &mut [f64; 4], m_extr: &mut f64| {
            seg.e_loc = *acc_t * seg.diff;
            // e_extr = e_loc²/e_loc(P), capped at e_loc: where bisection made the
            // error grow (pre-asymptotic), the extrapolation would exclude the interval
            // from its own refinement.
            let e_extr = match seg.parent_e_loc {
                Some(p) if p > seg.e_loc => seg.e_loc * seg.e_loc / p,
                _ => seg.e_loc,
            };
            *m_extr = m_extr.max(e_extr);
            for (t, s) in total.iter_mut().zip(&seg.rules.simpson) {
                *t += *acc_t * s;
            }
            *acc_t *= seg.rules.transparency;
        };
        for &i in &ws.order {
            visit(
                &mut ws.segs[i as usize],
                &mut acc_t,
                &mut total,
                &mut m_extr,
            );
        }
        // Generate initial intervals while the ray is still transparent enough.
        while acc_t >= params.min_transparency {
            let Some((sl, sr, first)) = generator.next() else {
                break;
            };
            let l = match (first, last_right) {
                (false, Some(r)) => r,
                _ => eval(sl, &mut pass_info.evaluations),
            };
            let h = sr - sl;
            let m = eval(sl + 0.5 * h, &mut pass_info.evaluations);
            let r = eval(sr, &mut pass_info.evaluations);
            last_right = Some(r);
            let mut seg = Seg::new(sl, h, l, m, r, None);
            visit(&mut seg, &mut acc_t, &mut total, &mut m_extr);
            ws.order.push(ws.segs.len() as u32);
            ws.segs.push(seg);
            pass_info.generated += 1;
        }
        pass_info.intervals = ws.order.len() as u32;
        evaluations += pass_info.evaluations;
        ws.passes.push(pass_info);
        pass_info = PassInfo::default();

        let norm = total.iter().fold(0.0f64, |a, &x| a.max(x.abs()));
        let converged = s_prev.is_some_and(|p| {
            let e_glob = p
                .iter()
                .zip(&total)
                .fold(0.0f64, |a, (x, y)| a.max((x - y).abs()));
            e_glob <= params.ctol * norm
        });
        let tagged = |s: &Seg| s.e_loc > 0.0 && s.e_loc >= m_extr && s.depth < params.max_depth;
        let refine = if converged {
            0
        } else {
            ws.segs.iter().filter(|s| tagged(s)).count()
        };
        if refine == 0 || ws.order.len() + refine > params.max_intervals {
            let terminated = acc_t < params.min_transparency && !generator.done();
            return Integral {
                color: [total[0], total[1], total[2]],
                transparency: acc_t,
                evaluations,
                passes,
                terminated,
            };
        }
        s_prev = Some(total);
        passes += 1;
        // Bisect the tagged intervals; only the quarter points are new.
        ws.next.clear();
        for &i in &ws.order {
            ws.next.push(i);
            if !tagged(&ws.segs[i as usize]) {
                continue;
            }
            let seg = ws.segs[i as usize];
            let half = 0.5 * seg.h;
            let parent = Some((seg.e_loc, seg.depth + 1));
            let ql = eval(seg.sl + 0.25 * seg.h, &mut pass_info.evaluations);
            let qr = eval(seg.sl + 0.75 * seg.h, &mut pass_info.evaluations);
            ws.segs[i as usize] = Seg::new(seg.sl, half, seg.l, ql, seg.m, parent);
            ws.next.push(ws.segs.len() as u32);
            ws.segs
                .push(Seg::new(seg.sl + half, half, seg.m, qr, seg.r, parent));
        }
        pass_info.refined = refine as u32;
        std::mem::swap(&mut ws.order, &mut ws.next);
    }
}
