//! Re-bricking off the render thread. A colormap or bricking change becomes a
//! [`Request`]; one worker thread runs relevance → clustering → packing for it
//! (`core::bricking::prepare_cached`, bricked with the blend mode's relevance colormap
//! as `render --blend` is, SPEC §12) while the window keeps drawing the current set. Requests
//! that arrive while one is being prepared coalesce: only the newest waiting one runs
//! next, the ones it replaced are reported as superseded by it.
//!
//! A chunked source ([`Bricked::Chunked`]) is read lazily, as `render` reads it: each
//! change reads the chunks its colormap needs (`core::lazy`), brings the pyramid up to
//! date with them and hands back the chunk-backed volume its bricks are uploaded from.

use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use crate::core::Blend;
use crate::core::amr::AmrCache;
use crate::core::blend::relevance_colormap;
use crate::core::bricking::{self, BrickingOptions, Prepared};
use crate::core::chunked::ChunkSource;
use crate::core::chunkindex::ChunkIndex;
use crate::core::lazy::LazyVolume;
use crate::core::pyramid::{Pyramid, PyramidOptions};
use crate::core::{Error, TransferFunction, Volume};

/// What the worker bricks.
pub enum Bricked {
    /// A volume in memory with its pyramid, built once.
    InMemory {
        volume: Arc<Volume>,
        pyramid: Arc<Pyramid>,
    },
    /// A chunked source whose chunks are read as colormaps need them.
    Chunked(ChunkedInput),
}

/// A chunked source opened for lazy reading (its index built or read from its sidecar).
pub struct ChunkedInput {
    pub source: Box<dyn ChunkSource>,
    pub index: Arc<ChunkIndex>,
    /// Most bytes of decoded chunks held at once.
    pub budget: u64,
    pub pyramid: PyramidOptions,
}

/// One change to prepare.
pub struct Request {
    /// Increasing id of the edit.
    pub id: u64,
    /// The colormap drawn (the bricks follow its relevance for `blend`).
    pub tf: TransferFunction,
    pub options: BrickingOptions,
    pub blend: Blend,
}

/// A prepared change (or why it failed).
pub struct Done {
    pub id: u64,
    pub tf: TransferFunction,
    pub options: BrickingOptions,
    pub blend: Blend,
    pub prepared: crate::core::Result<Prepared>,
    /// A chunked source's chunk-backed volume holding what the bricks read (the
    /// in-memory volume never changes: `None`).
    pub volume: Option<Arc<Volume>>,
    /// Chunks read from a chunked source so far (0 in memory).
    pub chunks_read: u64,
    /// Wall time of the preparation, ms.
    pub wall_ms: f64,
}

#[derive(Default)]
struct Waiting {
    next: Option<Request>,
    quit: bool,
}

/// The worker and its mailbox.
pub struct Rebricker {
    mailbox: Arc<(Mutex<Waiting>, Condvar)>,
    done: Receiver<Done>,
    worker: Option<JoinHandle<()>>,
}

impl Rebricker {
    /// Starts the worker for `what`.
    pub fn start(what: Bricked) -> Rebricker {
        let mailbox = Arc::new((Mutex::new(Waiting::default()), Condvar::new()));
        let (tx, done) = channel();
        let mb = mailbox.clone();
        let worker = std::thread::Builder::new()
            .name("sparsevol rebrick".into())
            .spawn(move || match what {
                Bricked::InMemory { volume, pyramid } => work(&volume, &pyramid, &mb, &tx),
                Bricked::Chunked(input) => work_lazily(&input, &mb, &tx),
            })
            .ok();
        Rebricker {
            mailbox,
            done,
            worker,
        }
    }

    /// Queues `req`; returns the id of a waiting request it replaced (coalesced).
    pub fn submit(&self, req: Request) -> Option<u64> {
        let (lock, cv) = &*self.mailbox;
        let mut w = lock.lock().unwrap_or_else(|e| e.into_inner());
        let replaced = w.next.replace(req).map(|r| r.id);
        cv.notify_one();
        replaced
    }

    /// A finished preparation, if any (never blocks).
    pub fn poll(&self) -> Option<Done> {
        let mut last = None;
        // Only the newest finished set matters; older ones are superseded.
        while let Ok(d) = self.done.try_recv() {
            last = Some(d);
        }
        last
    }

    /// Waits for the preparation of request `id` (or a newer one); `None` when the
    /// worker has ended.
    pub fn wait_for(&self, id: u64) -> Option<Done> {
        loop {
            let d = self.done.recv().ok()?;
            if d.id >= id {
                return Some(d);
            }
        }
    }

    /// True when the worker thread could not be started.
    pub fn is_dead(&self) -> bool {
        self.worker.as_ref().is_none_or(|w| w.is_finished())
    }
}

impl Drop for Rebricker {
    fn drop(&mut self) {
        let (lock, cv) = &*self.mailbox;
        lock.lock().unwrap_or_else(|e| e.into_inner()).quit = true;
        cv.notify_one();
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

/// The next request to prepare, or `None` once the worker is told to quit.
fn next_request(mailbox: &(Mutex<Waiting>, Condvar)) -> Option<Request> {
    let (lock, cv) = mailbox;
    let mut w = lock.lock().unwrap_or_else(|e| e.into_inner());
    loop {
        if w.quit {
            return None;
        }
        if let Some(r) = w.next.take() {
            return Some(r);
        }
        w = cv.wait(w).unwrap_or_else(|e| e.into_inner());
    }
}

fn work(
    volume: &Volume,
    pyramid: &Pyramid,
    mailbox: &(Mutex<Waiting>, Condvar),
    tx: &Sender<Done>,
) {
    // The previous colormap's AMR hierarchy: a change re-clusters only the boxes it can
    // reach (the result equals a from-scratch `prepare` exactly).
    let mut cache = AmrCache::new();
    while let Some(req) = next_request(mailbox) {
        let t = Instant::now();
        // MIP/minIP keep cells by their value range against the visible values, not by
        // opacity: the same derived table `render --blend` bricks with. The cache
        // compares relevance tables, so a mode switch re-clusters what it changes.
        let relevance = relevance_colormap(&req.tf, req.blend, req.options.alpha_thres);
        let prepared =
            bricking::prepare_cached(volume, pyramid, &relevance, &req.options, &mut cache);
        if tx.send(Done::of(req, prepared, None, 0, t)).is_err() {
            return;
        }
    }
}

/// [`work`] for a chunked source: each request reads the chunks it needs (chunks stay
/// cached under the budget between requests) and brings the pyramid up to date with
/// them ([`LazyVolume::prepare`]).
fn work_lazily(input: &ChunkedInput, mailbox: &(Mutex<Waiting>, Condvar), tx: &Sender<Done>) {
    let mut lazy = LazyVolume::new(&*input.source, input.index.clone(), input.budget);
    while let Some(req) = next_request(mailbox) {
        let t = Instant::now();
        let relevance = relevance_colormap(&req.tf, req.blend, req.options.alpha_thres);
        let (got, chunks_read) = match &mut lazy {
            Ok(l) => (
                l.prepare(&relevance, &req.options, input.pyramid),
                l.counters().chunks_read,
            ),
            // The index was built from this source, so this does not happen; if it
            // did, every edit would say why.
            Err(e) => (Err(Error::invalid("chunked source", e.to_string())), 0),
        };
        let (prepared, volume) = match got {
            Ok(g) => (Ok(g.prepared), Some(Arc::new(g.volume))),
            Err(e) => (Err(e), None),
        };
        if tx
            .send(Done::of(req, prepared, volume, chunks_read, t))
            .is_err()
        {
            return;
        }
    }
}

impl Done {
    /// The answer to `req`, whose preparation began at `started`.
    fn of(
        req: Request,
        prepared: crate::core::Result<Prepared>,
        volume: Option<Arc<Volume>>,
        chunks_read: u64,
        started: Instant,
    ) -> Done {
        Done {
            id: req.id,
            tf: req.tf,
            options: req.options,
            blend: req.blend,
            prepared,
            volume,
            chunks_read,
            wall_ms: started.elapsed().as_secs_f64() * 1e3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::datasets;
    use crate::core::pyramid::PyramidOptions;

    #[test]
    fn requests_coalesce_to_the_newest() {
        let volume = datasets::generate("molecule", 0.25, 1, &|_, _| {}).unwrap();
        let tf = datasets::default_colormap("molecule", &volume).unwrap();
        let pyramid = Pyramid::build(&volume, PyramidOptions::default(), &|_, _| {}).unwrap();
        let mut options = BrickingOptions::default();
        options.pack.texel_bytes = volume.voxel_type().texel_size() as u32;
        let want = bricking::prepare(&volume, &pyramid, &tf, &options).unwrap();
        let rb = Rebricker::start(Bricked::InMemory {
            volume: Arc::new(volume),
            pyramid: Arc::new(pyramid),
        });
        let mut replaced = Vec::new();
        for id in 1..=20 {
            let r = rb.submit(Request {
                id,
                tf: tf.clone(),
                options,
                blend: Blend::Composite,
            });
            replaced.extend(r);
        }
        // Wait until the newest has come back.
        let mut seen = Vec::new();
        let t = Instant::now();
        while seen.last() != Some(&20) {
            assert!(t.elapsed().as_secs() < 60, "worker did not finish");
            if let Some(d) = rb.poll() {
                assert_eq!(d.prepared.as_ref().unwrap().tree.bricks, want.tree.bricks);
                seen.push(d.id);
            }
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        // Quick requests coalesce: the newest always runs, some older ones never do.
        assert!(!replaced.is_empty(), "20 quick requests should coalesce");
        assert!(!replaced.contains(&20));
        assert!(seen.windows(2).all(|w| w[0] < w[1]));
    }
}
