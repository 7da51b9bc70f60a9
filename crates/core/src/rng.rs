//! Seeded random numbers.
//!
//! - [`seeded`] gives vigil's own deterministic stream for a seed (PCG64, seeded through numpy's
//!   `SeedSequence`, so it is well mixed even for seeds 0, 1, 2, ...).
//! - [`derive_seed`] splits one user seed into independent sub-seeds (per episode, per worker, per purpose).
//! - [`NumpyGenerator`] re-implements `numpy.random.Generator(PCG64(SeedSequence(seed)))` bit for bit
//!   (the generator gymnasium's `np_random(seed)` returns) for the draws vigil needs: `integers`, `random`
//!   and `uniform`. PushT resets use it so that seed `s` gives gym-pusht's reset for seed `s`.
//!   `tests/fixtures` of `vigil-envs` checks it against numpy's own output.

use rand::RngCore as _;
/// The generator every seeded stream uses (numpy's PCG64).
pub use rand_pcg::Pcg64;

/// numpy `SeedSequence` constants (numpy/random/bit_generator.pyx).
const INIT_A: u32 = 0x43b0_d7e5;
const MULT_A: u32 = 0x931e_8875;
const INIT_B: u32 = 0x8b51_f9dd;
const MULT_B: u32 = 0x58f3_8ded;
const MIX_MULT_L: u32 = 0xca01_f9dd;
const MIX_MULT_R: u32 = 0x4973_f715;
const XSHIFT: u32 = 16;
const POOL_SIZE: usize = 4;

/// numpy's `SeedSequence(entropy)` for a non-negative integer entropy (no spawn key).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SeedSequence {
    pool: [u32; POOL_SIZE],
}

fn hashmix(value: u32, hash_const: &mut u32) -> u32 {
    let mut v = value ^ *hash_const;
    *hash_const = hash_const.wrapping_mul(MULT_A);
    v = v.wrapping_mul(*hash_const);
    v ^ (v >> XSHIFT)
}

fn mix(x: u32, y: u32) -> u32 {
    let r = MIX_MULT_L
        .wrapping_mul(x)
        .wrapping_sub(MIX_MULT_R.wrapping_mul(y));
    r ^ (r >> XSHIFT)
}

impl SeedSequence {
    /// `SeedSequence(entropy)` for a `u128` entropy (numpy accepts any non-negative Python int).
    pub fn new(entropy: u128) -> Self {
        // The entropy as little-endian 32-bit words; 0 is one word.
        let mut words = Vec::with_capacity(4);
        let mut n = entropy;
        if n == 0 {
            words.push(0);
        }
        while n > 0 {
            words.push((n & 0xffff_ffff) as u32);
            n >>= 32;
        }
        let mut pool = [0_u32; POOL_SIZE];
        let mut hash_const = INIT_A;
        for (i, slot) in pool.iter_mut().enumerate() {
            *slot = hashmix(words.get(i).copied().unwrap_or(0), &mut hash_const);
        }
        for i_src in 0..POOL_SIZE {
            for i_dst in 0..POOL_SIZE {
                if i_src != i_dst {
                    let h = hashmix(pool[i_src], &mut hash_const);
                    pool[i_dst] = mix(pool[i_dst], h);
                }
            }
        }
        for &w in words.iter().skip(POOL_SIZE) {
            for slot in &mut pool {
                let h = hashmix(w, &mut hash_const);
                *slot = mix(*slot, h);
            }
        }
        Self { pool }
    }

    /// `generate_state(n_words, np.uint32)`.
    pub fn generate_state_u32(&self, n_words: usize) -> Vec<u32> {
        let mut hash_const = INIT_B;
        (0..n_words)
            .map(|i| {
                let mut v = self.pool[i % POOL_SIZE] ^ hash_const;
                hash_const = hash_const.wrapping_mul(MULT_B);
                v = v.wrapping_mul(hash_const);
                v ^ (v >> XSHIFT)
            })
            .collect()
    }

    /// `generate_state(n_words, np.uint64)`: pairs of 32-bit words, little-endian.
    pub fn generate_state_u64(&self, n_words: usize) -> Vec<u64> {
        self.generate_state_u32(2 * n_words)
            .chunks_exact(2)
            .map(|w| u64::from(w[0]) | (u64::from(w[1]) << 32))
            .collect()
    }
}

/// numpy's `PCG64(SeedSequence(entropy))` bit generator (rand_pcg's `Lcg128Xsl64` is the same XSL-RR
/// 128/64 generator with the same seeding steps).
pub fn numpy_pcg64(entropy: u128) -> Pcg64 {
    let v = SeedSequence::new(entropy).generate_state_u64(4);
    let state = (u128::from(v[0]) << 64) | u128::from(v[1]);
    let inc = (u128::from(v[2]) << 64) | u128::from(v[3]);
    Pcg64::new(state, inc)
}

/// vigil's deterministic random stream for a seed.
pub fn seeded(seed: u64) -> Pcg64 {
    numpy_pcg64(u128::from(seed))
}

/// An independent sub-seed of `seed` for `stream` (e.g. episode index, worker index, or a purpose tag).
///
/// Uses `SeedSequence([seed, stream])`-style mixing, so sub-seeds of nearby seeds are unrelated.
pub fn derive_seed(seed: u64, stream: u64) -> u64 {
    // Entropy words: seed (2 words) then stream (2 words) then a tag word, so that the result differs from
    // both `seeded(seed)` and `seeded(stream)`.
    let entropy = u128::from(seed) | (u128::from(stream) << 64);
    let mut g = numpy_pcg64(entropy ^ (0x5eed_u128 << 120));
    g.next_u64()
}

/// `numpy.random.Generator(PCG64(SeedSequence(seed)))`, for the draws vigil needs.
///
/// Matches numpy bit for bit: `integers` uses numpy's buffered Lemire method on 32-bit draws (the low
/// half of a 64-bit output first, then the high half), `random` uses 53-bit doubles.
#[derive(Debug, Clone)]
pub struct NumpyGenerator {
    bits: Pcg64,
    buffered_u32: Option<u32>,
}

impl NumpyGenerator {
    /// The generator gymnasium's `seeding.np_random(seed)` returns.
    pub fn from_seed(seed: u64) -> Self {
        Self {
            bits: numpy_pcg64(u128::from(seed)),
            buffered_u32: None,
        }
    }

    /// The next raw 64-bit output (`PCG64.random_raw()`).
    pub fn next_u64(&mut self) -> u64 {
        self.bits.next_u64()
    }

    /// The next 32-bit output (numpy's buffered `next_uint32`).
    pub fn next_u32(&mut self) -> u32 {
        if let Some(v) = self.buffered_u32.take() {
            return v;
        }
        let v = self.bits.next_u64();
        self.buffered_u32 = Some((v >> 32) as u32);
        (v & 0xffff_ffff) as u32
    }

    /// `Generator.random()`: a double in `[0, 1)`.
    pub fn random(&mut self) -> f64 {
        (self.bits.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
    }

    /// `Generator.uniform(low, high)`.
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.random()
    }

    /// `Generator.integers(low, high)` (int64, `high` exclusive). Returns `low` when `high <= low + 1`.
    ///
    /// Ranges wider than 2^32 are not needed by vigil and are drawn with 64-bit Lemire, which numpy also
    /// uses there.
    pub fn integers(&mut self, low: i64, high: i64) -> i64 {
        let rng = high.wrapping_sub(low).wrapping_sub(1) as u64; // inclusive range size - 1
        if high <= low || rng == 0 {
            return low;
        }
        if let Ok(rng) = u32::try_from(rng) {
            if rng == u32::MAX {
                return low.wrapping_add(i64::from(self.next_u32()));
            }
            let rng_excl = rng + 1;
            let mut m = u64::from(self.next_u32()) * u64::from(rng_excl);
            let mut leftover = (m & 0xffff_ffff) as u32;
            if leftover < rng_excl {
                let threshold = (u32::MAX - rng) % rng_excl;
                while leftover < threshold {
                    m = u64::from(self.next_u32()) * u64::from(rng_excl);
                    leftover = (m & 0xffff_ffff) as u32;
                }
            }
            return low.wrapping_add((m >> 32) as i64);
        }
        // 64-bit Lemire (numpy's bounded_lemire_uint64).
        let rng_excl = rng.wrapping_add(1);
        let mut m = u128::from(self.next_u64()) * u128::from(rng_excl);
        let mut leftover = m as u64;
        if leftover < rng_excl {
            let threshold = (u64::MAX - rng) % rng_excl;
            while leftover < threshold {
                m = u128::from(self.next_u64()) * u128::from(rng_excl);
                leftover = m as u64;
            }
        }
        low.wrapping_add((m >> 64) as i64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integers_stay_in_range_and_are_deterministic() {
        let mut a = NumpyGenerator::from_seed(42);
        let mut b = NumpyGenerator::from_seed(42);
        for _ in 0..1000 {
            let x = a.integers(50, 450);
            assert!((50..450).contains(&x));
            assert_eq!(x, b.integers(50, 450));
            let u = a.uniform(-1.0, 1.0);
            assert!((-1.0..1.0).contains(&u));
            assert_eq!(u, b.uniform(-1.0, 1.0));
        }
        assert_eq!(a.integers(7, 8), 7);
    }

    #[test]
    fn derived_seeds_differ() {
        let s: std::collections::BTreeSet<u64> = (0..100)
            .flat_map(|i| (0..10).map(move |j| derive_seed(i, j)))
            .collect();
        assert_eq!(s.len(), 1000);
        assert_eq!(derive_seed(3, 4), derive_seed(3, 4));
    }
}
