//! The one seeded pseudo-random generator of the crate, and the SplitMix64 hash.
//!
//! Everything random in flowmatch is reproducible: a fixed seed, a fixed sequence, on every
//! machine. [`Rng`] is one type with two streams, each kept because some output depends on it
//! bit for bit:
//! - [`Rng::new`]: **SplitMix64** (Steele, Lea, Flood 2014): `s += 0x9e3779b97f4a7c15`, output
//!   `mix(s)`. The default; used for sampling (metrics).
//! - [`Rng::lcg`]: Knuth's MMIX linear congruential generator
//!   `s <- 6364136223846793005 s + 1442695040888963407`, output `s` (its low bits are weak: use
//!   the high ones, as [`Rng::uniform`] does). Used by the Hodge solver's start block and by tests.
//!
//! [`hash_uniform`] is a stateless counter-based variant (a pure function of seed, row and
//! column) for matrices whose entries must not depend on the order they are drawn in: the
//! eigensolver's start block and the probe functions of its sign convention.

/// The SplitMix64 increment (odd, `2^64 / golden ratio`).
const GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;

/// One SplitMix64 step from state `x`: `mix(x + GAMMA)` (the output of a stream whose state was
/// `x`). Also a good 64-bit hash.
#[inline]
pub fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(GAMMA);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// Uniform in `[-1, 1)`, a pure function of `(seed, i, j)` (nested [`splitmix64`] hashes).
#[inline]
pub fn hash_uniform(seed: u64, i: usize, j: usize) -> f64 {
    let h = splitmix64(seed ^ splitmix64((i as u64) ^ splitmix64(j as u64 ^ 0xabcd_ef01)));
    ((h >> 11) as f64) * (2.0 / (1u64 << 53) as f64) - 1.0
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Stream {
    SplitMix64,
    Lcg,
}

/// A seeded generator (module doc for the two streams).
#[derive(Clone, Debug)]
pub struct Rng {
    state: u64,
    stream: Stream,
}

impl Rng {
    /// SplitMix64 seeded with `seed` (every seed is valid, 0 included).
    pub fn new(seed: u64) -> Rng {
        Rng {
            state: seed,
            stream: Stream::SplitMix64,
        }
    }

    /// Knuth's MMIX LCG seeded with `seed`; the first output is `a * seed + c`.
    pub fn lcg(seed: u64) -> Rng {
        Rng {
            state: seed,
            stream: Stream::Lcg,
        }
    }

    /// The next 64 bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        match self.stream {
            Stream::SplitMix64 => {
                let out = splitmix64(self.state);
                self.state = self.state.wrapping_add(GAMMA);
                out
            }
            Stream::Lcg => {
                self.state = self
                    .state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                self.state
            }
        }
    }

    /// Uniform in `[0, 1)`: the top 53 bits of [`Rng::next_u64`] over `2^53`.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `0..n` (`n > 0`): the high word of `next_u64() * n` (bias below `n / 2^64`).
    #[inline]
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_match_their_reference_definitions() {
        // SplitMix64 reference values for seed 1234567 (Vigna's splitmix64.c).
        let mut r = Rng::new(1234567);
        let want = [
            6457827717110365317u64,
            3203168211198807973,
            9817491932198370423,
        ];
        for w in want {
            assert_eq!(r.next_u64(), w);
        }
        // LCG: the recurrence itself.
        let mut r = Rng::lcg(7);
        let s1 = 7u64
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let s2 = s1
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        assert_eq!((r.next_u64(), r.next_u64()), (s1, s2));
    }

    #[test]
    fn uniform_and_below_stay_in_range_and_cover_it() {
        for mut r in [Rng::new(0), Rng::lcg(0)] {
            let mut hits = [0usize; 10];
            for _ in 0..10_000 {
                let u = r.uniform();
                assert!((0.0..1.0).contains(&u));
                hits[r.below(10)] += 1;
            }
            assert!(hits.iter().all(|&h| (800..1200).contains(&h)), "{hits:?}");
        }
        let h = hash_uniform(3, 4, 5);
        assert!((-1.0..1.0).contains(&h));
        assert_eq!(h, hash_uniform(3, 4, 5));
        assert_ne!(h, hash_uniform(3, 5, 4));
    }
}
