//! Helpers shared by the unit tests.

/// A 64-bit linear congruential generator (Knuth's MMIX constants): reproducible draws,
/// uniform in [-1, 1), for test data, without a dependency.
pub(crate) struct Lcg(pub(crate) u64);

impl Lcg {
    pub(crate) fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}
