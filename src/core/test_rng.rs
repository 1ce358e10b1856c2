//! The unit tests' pseudo-random numbers: a seeded linear congruential generator
//! (Knuth's MMIX constants), so that every run on every machine draws the same cases.

/// A seeded generator; [`Lcg::next`] is its whole state, the other draws its 31 high
/// bits.
pub(crate) struct Lcg(u64);

impl Lcg {
    pub(crate) fn new(seed: u64) -> Self {
        Lcg(seed)
    }

    /// The next state, all 64 bits (its high bits are the most random).
    pub(crate) fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0
    }

    /// The next 31 random bits.
    pub(crate) fn bits(&mut self) -> u64 {
        self.next() >> 33
    }

    /// Uniform in `[0, 1]`: the f32 rounding of 31 bits gives 1.0 about once in 2²⁵
    /// draws (the callers index with `% n` or clamp slices, so it stays in bounds).
    pub(crate) fn unit(&mut self) -> f32 {
        self.bits() as f32 / (1u64 << 31) as f32
    }

    /// Uniform in `[0, 1)`, as an f64 of the same 31 bits.
    pub(crate) fn unit_f64(&mut self) -> f64 {
        self.bits() as f64 / (1u64 << 31) as f64
    }

    /// Uniform in `0 .. n` (`n > 0`).
    pub(crate) fn below(&mut self, n: usize) -> usize {
        self.bits() as usize % n
    }
}
