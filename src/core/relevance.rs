//! Relevance from opacity (SPEC §3): a cell is relevant when the largest opacity it can
//! produce, corrected from the reference distance to the cell's diagonal, exceeds
//! `alpha_thres`.
//!
//! The test is the same at every pyramid level (the stored range of a coarse cell is the
//! union of its finest cells' ranges, and the diagonal is always the finest cell's), so a
//! coarse cell is relevant iff some finest cell under it is.

use super::brick::CellBox;
use super::pyramid::{Codec, Level, Pyramid};
use super::transfer::TransferFunction;

/// Default opacity threshold.
pub const DEFAULT_ALPHA_THRES: f32 = 0.03;

/// The relevance test for one colormap and volume spacing.
#[derive(Clone, Debug)]
pub struct Relevance<'a> {
    tf: &'a TransferFunction,
    codec: Codec,
    /// Threshold on the table opacity equivalent to the corrected test.
    table_thres: f32,
}

impl<'a> Relevance<'a> {
    /// The test for `tf` on a pyramid of a volume with `spacing`.
    pub fn new(
        tf: &'a TransferFunction,
        pyramid: &Pyramid,
        spacing: [f32; 3],
        alpha_thres: f32,
    ) -> Self {
        let d = spacing.iter().map(|s| s * s).sum::<f32>().sqrt();
        let d0 = tf.unit_distance(spacing);
        Relevance {
            tf,
            codec: pyramid.codec,
            table_thres: tf.table_alpha_threshold(alpha_thres, d, d0),
        }
    }

    /// True when a cell with `[min, max]` codes is relevant.
    #[inline]
    pub fn test(&self, minmax: [u16; 2]) -> bool {
        self.tf
            .max_alpha(self.codec.value(minmax[0]), self.codec.value(minmax[1]))
            > self.table_thres
    }

    /// Tags of the cells of `region` (level coordinates) at `level`, x fastest.
    pub fn tags(&self, level: &Level, region: &CellBox) -> Vec<bool> {
        let [sx, sy, sz] = region.size();
        let mut tags = Vec::with_capacity((sx * sy * sz) as usize);
        for k in region.lo[2]..region.hi[2] {
            for j in region.lo[1]..region.hi[1] {
                let start = level.index(region.lo[0], j, k);
                tags.extend(
                    level.minmax[start..start + sx as usize]
                        .iter()
                        .map(|&m| self.test(m)),
                );
            }
        }
        tags
    }

    /// Relevance of every cell of `level`, in parallel (statistics and tests; the
    /// colormap-change path never calls this on the finest level).
    pub fn all(&self, level: &Level) -> Vec<bool> {
        use rayon::prelude::*;
        level.minmax.par_iter().map(|&m| self.test(m)).collect()
    }
}
