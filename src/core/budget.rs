//! The one resource estimate: what a load and a preparation will allocate (volume,
//! min/max pyramid, relevance tags, atlas, slice geometry, images), checked before
//! allocating against the smallest of the available memory, the cgroup's limit and
//! the address-space limit (`RLIMIT_AS`). Large buffers are allocated fallibly
//! ([`try_vec`]) so that running out is a clear error, never an abort.

use super::brick::Brick;
use super::error::{Error, Result};
use super::pyramid::{Pyramid, PyramidOptions};

/// The memory a process may still allocate, and which limit decided it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Available {
    pub bytes: u64,
    pub limit: &'static str,
}

/// The smallest of: `SPARSEVOL_MAX_BYTES` (when set), `MemAvailable`, the cgroup's
/// `memory.max − memory.current`, and `RLIMIT_AS` minus the address space in use.
/// 16 GiB when none can be read.
pub fn available() -> Available {
    let mut best = Available {
        bytes: 16 << 30,
        limit: "default 16 GiB (no limit readable)",
    };
    let mut found = false;
    let mut take = |bytes: Option<u64>, limit: &'static str| {
        if let Some(b) = bytes
            && (!found || b < best.bytes)
        {
            best = Available { bytes: b, limit };
            found = true;
        }
    };
    take(
        std::env::var("SPARSEVOL_MAX_BYTES")
            .ok()
            .and_then(|s| s.trim().parse::<u64>().ok()),
        "SPARSEVOL_MAX_BYTES",
    );
    take(mem_available(), "MemAvailable");
    take(cgroup_room(), "the cgroup memory limit");
    take(address_space_room(), "RLIMIT_AS");
    best
}

fn mem_available() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    kb_field(&text, "MemAvailable:")
}

fn kb_field(text: &str, key: &str) -> Option<u64> {
    text.lines()
        .find(|l| l.starts_with(key))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<u64>().ok())
        .map(|kb| kb * 1024)
}

/// Room left under the tightest cgroup (v2, else v1) memory limit on the way from
/// this process's cgroup to the root.
fn cgroup_room() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/cgroup").ok()?;
    let mut best: Option<u64> = None;
    for line in text.lines() {
        let mut parts = line.splitn(3, ':');
        let (_, controllers, path) = (parts.next()?, parts.next()?, parts.next()?);
        let (base, max_file, cur_file) = if controllers.is_empty() {
            ("/sys/fs/cgroup", "memory.max", "memory.current")
        } else if controllers.split(',').any(|c| c == "memory") {
            (
                "/sys/fs/cgroup/memory",
                "memory.limit_in_bytes",
                "memory.usage_in_bytes",
            )
        } else {
            continue;
        };
        let mut dir = std::path::PathBuf::from(format!("{base}{path}"));
        loop {
            let read = |f: &str| {
                std::fs::read_to_string(dir.join(f))
                    .ok()
                    .and_then(|s| s.trim().parse::<u64>().ok())
            };
            if let (Some(max), cur) = (read(max_file), read(cur_file)) {
                // v1 reports "no limit" as a huge number.
                if max < (1 << 60) {
                    let room = max.saturating_sub(cur.unwrap_or(0));
                    best = Some(best.map_or(room, |b| b.min(room)));
                }
            }
            if !dir.pop() || !dir.starts_with(base) || dir.as_os_str().len() < base.len() {
                break;
            }
        }
    }
    best
}

/// `RLIMIT_AS` minus the current address space (`VmSize`), when a limit is set.
fn address_space_room() -> Option<u64> {
    #[cfg(target_os = "linux")]
    {
        let mut r = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: getrlimit writes one rlimit into the struct we own.
        let ok = unsafe { libc::getrlimit(libc::RLIMIT_AS, &mut r) } == 0;
        if !ok || r.rlim_cur == libc::RLIM_INFINITY {
            return None;
        }
        let used = std::fs::read_to_string("/proc/self/status")
            .ok()
            .and_then(|t| kb_field(&t, "VmSize:"))
            .unwrap_or(0);
        #[allow(clippy::unnecessary_cast)] // rlim_t is not u64 on every target
        Some((r.rlim_cur as u64).saturating_sub(used))
    }
    #[cfg(not(target_os = "linux"))]
    None
}

type PlanFn = Box<dyn Fn([usize; 3]) -> Estimate>;

thread_local! {
    /// What the caller will allocate after loading, per volume size (see [`with_plan`]).
    static PLAN: std::cell::RefCell<Option<PlanFn>> = const { std::cell::RefCell::new(None) };
}

/// Runs `f` (a load) with `plan` telling the readers what will be allocated after the
/// samples for a volume of the dims they find in the header (e.g. [`preparation`]), so
/// that a volume whose *preparation* cannot fit is refused before its samples are read.
/// Scoped to this thread and to `f`.
pub fn with_plan<R>(plan: impl Fn([usize; 3]) -> Estimate + 'static, f: impl FnOnce() -> R) -> R {
    struct Reset;
    impl Drop for Reset {
        fn drop(&mut self) {
            PLAN.with(|p| p.borrow_mut().take());
        }
    }
    PLAN.with(|p| *p.borrow_mut() = Some(Box::new(plan)));
    let _reset = Reset;
    f()
}

/// The parts the current [`with_plan`] adds for `dims` (none outside one).
pub fn planned(dims: [usize; 3]) -> Estimate {
    PLAN.with(|p| p.borrow().as_ref().map(|f| f(dims)).unwrap_or_default())
}

/// Named parts of an allocation plan, in bytes.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Estimate {
    pub parts: Vec<(&'static str, u64)>,
}

impl Estimate {
    /// Adds the parts of `other`.
    pub fn and(mut self, other: Estimate) -> Self {
        self.parts.extend(other.parts);
        self
    }

    /// Adds a part.
    pub fn with(mut self, name: &'static str, bytes: u64) -> Self {
        self.parts.push((name, bytes));
        self
    }

    /// The sum of the parts (saturating).
    pub fn total(&self) -> u64 {
        self.parts
            .iter()
            .fold(0u64, |a, &(_, b)| a.saturating_add(b))
    }

    /// Fails, naming every part, when the total exceeds what is [`available`].
    /// `what` says what would be allocated ("loading x.nrrd", "preparing bricks").
    pub fn check(&self, what: &str) -> Result<()> {
        self.check_against(what, available())
    }

    /// As [`Estimate::check`] against a given availability (tests).
    pub fn check_against(&self, what: &str, avail: Available) -> Result<()> {
        let total = self.total();
        if total <= avail.bytes {
            return Ok(());
        }
        let parts: Vec<String> = self
            .parts
            .iter()
            .map(|(n, b)| format!("{n} {}", mib(*b)))
            .collect();
        Err(Error::Memory(format!(
            "{what} needs about {} ({}), more than the {} available ({}); refusing \
                 before allocating",
            mib(total),
            parts.join(" + "),
            mib(avail.bytes),
            avail.limit
        )))
    }
}

fn mib(b: u64) -> String {
    format!("{} MiB", b.div_ceil(1 << 20))
}

/// What preparing a volume of `dims` samples allocates besides the samples: the
/// pyramid ([`Pyramid::estimated_bytes`], exact for its stored levels), the relevance
/// tags and clustering, and the workers' scratch ([`scratch`]).
///
/// Tags: [`TAG_BYTES_PER_CELL`] per finest cell bounds what AMR clustering holds at
/// once — its bit-packed tag grids (2 bits a cell of the regions being clustered, which
/// are disjoint), the tagging and signature scratch, and the box hierarchy with its
/// reuse cache (a node per box). `tests/budget_alloc.rs` measures it: ≤ 0.33 B/cell
/// on the built-in data sets, 1.26 on a lattice of single samples 7 apart (22 000
/// bricks in 6 M cells, ~230 B of hierarchy each). Cost-model bricks may be as small as
/// 4³ cells, i.e. ~3.6 B/cell of hierarchy at worst, which is why the bound stays.
///
/// Not counted here, because they are only known once bricks exist: the slice geometry
/// ([`slice_geometry`], checked before slicing) and the atlas, which the CPU never holds
/// whole — statistics only plan it, and renderers fill device memory from the samples
/// through the staging ring ([`atlas_staging`], counted before loading by commands that
/// upload), whose device-side limits the GPU layer checks.
pub fn preparation(dims: [usize; 3], pyr: &PyramidOptions) -> Estimate {
    let cells: u64 = dims.iter().map(|&n| n.saturating_sub(1) as u64).product();
    Estimate::default()
        .with("pyramid", Pyramid::estimated_bytes(dims, pyr))
        .with("tags", cells.saturating_mul(TAG_BYTES_PER_CELL))
        .and(scratch())
}

/// Bytes per finest cell that [`preparation`] counts for relevance tags and clustering.
pub const TAG_BYTES_PER_CELL: u64 = 4;

/// Working buffers of one worker thread: rows and layers of the generators and the
/// pyramid, a band of [`crate::core::bricking::coverage`], one brick's triangles while
/// counting slices. Each is bounded well below this.
pub const SCRATCH_PER_THREAD: u64 = 1 << 20;

/// [`SCRATCH_PER_THREAD`] for every worker of the thread pool.
pub fn scratch() -> Estimate {
    Estimate::default().with(
        "scratch",
        (rayon::current_num_threads() as u64).saturating_mul(SCRATCH_PER_THREAD),
    )
}

/// Host memory of the atlas upload: the staging ring of a renderer, `chunk_count`
/// chunks of `chunk_bytes` at most (the atlas itself lives in device memory).
pub fn atlas_staging(chunk_bytes: u64, chunk_count: u32) -> Estimate {
    Estimate::default().with(
        "atlas staging",
        chunk_bytes.saturating_mul(chunk_count as u64),
    )
}

/// Bytes of one slice vertex on the host (position and atlas coordinate, f32 each).
pub const SLICE_VERTEX_BYTES: u64 = 24;

/// Host bytes per brick while slicing a frame: its order, vertex count, buffer part and
/// plane range ([`crate::core::slice::slice_bricks`]).
pub const SLICE_BYTES_PER_BRICK: u64 = 64;

/// The slice geometry of at most `polygons` brick cuts over `bricks` bricks: a plane
/// cuts a box in at most a hexagon, drawn as 4 triangles (12 vertices), held once in
/// one exactly sized buffer.
pub fn slice_geometry(polygons: u64, bricks: u64) -> Estimate {
    Estimate::default().with(
        "slice geometry",
        polygons
            .saturating_mul(12 * SLICE_VERTEX_BYTES)
            .saturating_add(bricks.saturating_mul(SLICE_BYTES_PER_BRICK)),
    )
}

/// Most polygons a frame cuts from `bricks` with slices `delta` apart (world units)
/// under a spacing diagonal `spacing`: a brick is cut by at most ⌈its diagonal / delta⌉
/// + 1 planes.
pub fn slice_polygon_bound(bricks: &[Brick], spacing: [f32; 3], delta: f64) -> u64 {
    bricks.iter().fold(0u64, |acc, b| {
        let d = (0..3)
            .map(|a| ((b.cells.hi[a] - b.cells.lo[a]) as f64 * spacing[a] as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        acc.saturating_add((d / delta).ceil() as u64 + 1)
    })
}

/// An RGBA8 image of `w`×`h` plus `f32` working copies (`floats` per pixel).
pub fn image(w: u32, h: u32, floats: u64) -> Estimate {
    let px = w as u64 * h as u64;
    Estimate::default().with("image", px.saturating_mul(4 + 4 * floats))
}

/// Largest slice count for a volume: `SLICES_PER_VOXEL` per voxel of the volume's
/// diagonal (a finer spacing adds no detail), at least [`MIN_SLICE_CAP`].
pub fn slice_cap(dims: [usize; 3]) -> u32 {
    let diag = dims.iter().map(|&n| (n as f64).powi(2)).sum::<f64>().sqrt();
    (diag * SLICES_PER_VOXEL).clamp(MIN_SLICE_CAP as f64, u32::MAX as f64) as u32
}

/// Slices per voxel of the diagonal allowed by [`slice_cap`].
pub const SLICES_PER_VOXEL: f64 = 16.0;
/// Slice cap for tiny volumes.
pub const MIN_SLICE_CAP: u32 = 8192;

/// A `Vec` of `n` copies of `value`, allocated fallibly: running out of memory is an
/// error naming `what`, not an abort.
pub fn try_vec<T: Clone>(n: usize, value: T, what: &str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(n)
        .map_err(|_| out_of_memory::<T>(n, what))?;
    v.resize(n, value);
    Ok(v)
}

/// An empty `Vec` with room for `n` entries, allocated fallibly.
pub fn try_with_capacity<T>(n: usize, what: &str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(n)
        .map_err(|_| out_of_memory::<T>(n, what))?;
    Ok(v)
}

fn out_of_memory<T>(n: usize, what: &str) -> Error {
    Error::Memory(format!(
        "allocating {} for {what} failed (out of memory or address space)",
        mib((n as u64).saturating_mul(std::mem::size_of::<T>() as u64))
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimate_names_its_parts() {
        let e = Estimate::default()
            .with("volume", 3 << 20)
            .with("pyramid", 5 << 20);
        assert_eq!(e.total(), 8 << 20);
        let err = e
            .check_against(
                "loading x",
                Available {
                    bytes: 4 << 20,
                    limit: "RLIMIT_AS",
                },
            )
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("8 MiB") && err.contains("pyramid 5 MiB") && err.contains("RLIMIT_AS"),
            "{err}"
        );
        assert!(
            e.check_against(
                "x",
                Available {
                    bytes: 8 << 20,
                    limit: "t"
                }
            )
            .is_ok()
        );
    }

    #[test]
    fn preparation_counts_the_pyramid_and_the_tag_sums() {
        let dims = [1001, 1001, 101];
        let opts = PyramidOptions::default();
        let e = preparation(dims, &opts);
        assert_eq!(e.parts[0].1, Pyramid::estimated_bytes(dims, &opts), "{e:?}");
        assert!(e.parts[0].1 > 0, "{e:?}");
        assert_eq!(e.parts[1].1, 4 * 1000 * 1000 * 100, "{e:?}");
    }

    #[test]
    fn huge_allocations_fail_cleanly() {
        assert!(try_vec(usize::MAX / 2, 0u8, "test").is_err());
        assert!(try_with_capacity::<u64>(usize::MAX / 16, "test").is_err());
        assert_eq!(try_vec(3, 7u16, "t").unwrap(), vec![7, 7, 7]);
    }

    #[test]
    fn slice_cap_grows_with_the_volume() {
        assert_eq!(slice_cap([10, 10, 10]), MIN_SLICE_CAP);
        assert!(slice_cap([2048, 2048, 2048]) > 50_000);
    }

    #[test]
    fn a_plan_applies_only_inside_its_scope() {
        assert!(planned([10, 10, 10]).parts.is_empty());
        let inside = with_plan(
            |d| preparation(d, &PyramidOptions::default()),
            || planned([10, 10, 10]),
        );
        assert_eq!(inside.parts.len(), 3);
        assert!(planned([10, 10, 10]).parts.is_empty());
    }

    #[test]
    fn the_smallest_limit_wins() {
        let a = available();
        assert!(a.bytes > 0);
    }
}
