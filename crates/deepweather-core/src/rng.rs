//! Counter-based random numbers: every draw is a pure function of (seed, stream, step, index),
//! so results do not depend on thread count or evaluation order (DESIGN §10).

/// SplitMix64 finaliser (Steele, Lea & Flood 2014): a bijective 64-bit mixer.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Named streams, so that different uses of randomness never share draws.
#[derive(Clone, Copy, Debug)]
#[repr(u64)]
pub enum Stream {
    Generator = 1,
    Rain = 2,
    Walk = 3,
    Reactions = 4,
    Growth = 5,
    Falling = 6,
}

/// A small sequential generator keyed by (seed, stream, step, index).
#[derive(Clone, Debug)]
pub struct Rng {
    state: u64,
}

impl Rng {
    /// The generator for one (seed, stream, step, index) key.
    #[inline]
    pub fn new(seed: u64, stream: Stream, step: u64, index: u64) -> Rng {
        let k = mix64(seed ^ mix64(stream as u64 ^ mix64(step ^ mix64(index))));
        Rng { state: k }
    }

    /// Next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix64(self.state)
    }

    /// Uniform in [0, 1).
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    #[inline]
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform integer in [0, n).
    #[inline]
    pub fn below(&mut self, n: u64) -> u64 {
        ((self.next_u64() as u128 * n as u128) >> 64) as u64
    }
}
