//! `view --report FILE.json`: what a session did, for tests and benchmarks.

use std::path::PathBuf;

use serde::Serialize;

/// p50 and p95 of a sample (nearest rank; zeros when empty).
#[derive(Clone, Copy, Debug, Default, Serialize, PartialEq)]
pub struct Percentiles {
    pub p50: f64,
    pub p95: f64,
    /// Sample size.
    pub n: usize,
}

/// Nearest-rank percentiles of `v`.
pub fn percentiles(v: &[f64]) -> Percentiles {
    if v.is_empty() {
        return Percentiles::default();
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let rank = |p: f64| s[((p * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1];
    Percentiles {
        p50: rank(0.50),
        p95: rank(0.95),
        n: s.len(),
    }
}

/// One colormap / bricking edit.
#[derive(Clone, Debug, Serialize)]
pub struct EditReport {
    /// The script line, or "panel".
    pub command: String,
    /// From applying the command to presenting the first frame drawn with its
    /// complete brick set.
    pub latency_ms: f64,
    /// Wall time of relevance + clustering + packing on the worker.
    pub rebrick_ms: f64,
    pub relevance_ms: f64,
    pub cluster_ms: f64,
    pub pack_ms: f64,
    /// Placing and uploading the set (render thread).
    pub upload_ms: f64,
    pub upload_bytes: u64,
    pub bricks: usize,
    /// Set when a newer edit arrived before this one ran: the id that replaced it.
    pub coalesced_into: Option<u64>,
    /// Why the edit could not be applied (the old set stayed).
    pub error: Option<String>,
}

impl EditReport {
    /// An edit that failed with `error`.
    pub fn failed(command: &str, error: String) -> Self {
        EditReport {
            command: command.into(),
            latency_ms: 0.0,
            rebrick_ms: 0.0,
            relevance_ms: 0.0,
            cluster_ms: 0.0,
            pack_ms: 0.0,
            upload_ms: 0.0,
            upload_bytes: 0,
            bricks: 0,
            coalesced_into: None,
            error: Some(error),
        }
    }
}

/// A screenshot taken.
#[derive(Clone, Debug, Serialize)]
pub struct Shot {
    pub path: PathBuf,
    pub width: u32,
    pub height: u32,
}

/// The whole session.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub device: String,
    pub present_mode: String,
    /// Frames presented.
    pub frames: u64,
    /// Time between presents.
    pub frame_ms: Percentiles,
    /// Time between presents while a re-brick was in flight.
    pub frame_ms_while_rebricking: Percentiles,
    pub edits: Vec<EditReport>,
    pub edit_latency_ms: Percentiles,
    pub screenshots: Vec<Shot>,
    /// Validation messages recorded (with `--validation`).
    pub validation_messages: Vec<String>,
    /// Chunks read from a chunked source over the session (`None` in memory).
    pub chunks_read: Option<u64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        let p = percentiles(&v);
        assert_eq!((p.p50, p.p95, p.n), (50.0, 95.0, 100));
        assert_eq!(percentiles(&[7.0]).p95, 7.0);
        assert_eq!(percentiles(&[]), Percentiles::default());
    }
}
