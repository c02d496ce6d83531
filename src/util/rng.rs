//! Deterministic pseudo-random numbers.
//!
//! xoshiro256** (Blackman & Vigna, 2018) seeded through SplitMix64. Everything random in the crate
//! (weight initialisation, ray batches, RANSAC samples, shuffles, the synthetic room) draws from this
//! generator, so a seed fixes every output bit on every machine. Streams that run in parallel are
//! derived with [`Rng::fork`] from a stream id, never shared between threads.

/// xoshiro256** generator.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rng {
    s: [u64; 4],
}

fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Rng {
    /// A generator whose whole stream is fixed by `seed`.
    pub fn new(seed: u64) -> Self {
        Rng::from_splitmix(seed)
    }

    /// The state of four consecutive outputs of splitmix64 started at `sm`.
    fn from_splitmix(mut sm: u64) -> Self {
        let s = [
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
        ];
        Rng { s }
    }

    /// An independent generator for sub-stream `stream` (e.g. a thread's chunk index or an image id).
    /// Depends only on this generator's seed state and `stream`, not on how many numbers were drawn
    /// from the forks before it.
    pub fn fork(&self, stream: u64) -> Self {
        Rng::from_splitmix(
            self.s[0] ^ self.s[2].rotate_left(17) ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03),
        )
    }

    /// Next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1) with 53 random bits.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    #[inline]
    pub fn uniform_range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform integer in [0, n) (Lemire's nearly-divisionless method; unbiased). `n` must be > 0.
    #[inline]
    pub fn below(&mut self, n: usize) -> usize {
        debug_assert!(n > 0);
        let n = n as u64;
        let mut m = (self.next_u64() as u128) * (n as u128);
        let mut l = m as u64;
        if l < n {
            let t = n.wrapping_neg() % n;
            while l < t {
                m = (self.next_u64() as u128) * (n as u128);
                l = m as u64;
            }
        }
        (m >> 64) as usize
    }

    /// Standard normal sample (Box-Muller, one value per call).
    pub fn normal(&mut self) -> f64 {
        loop {
            let u1 = self.uniform();
            if u1 > 0.0 {
                let u2 = self.uniform();
                return (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
            }
        }
    }

    /// Fisher-Yates shuffle in place.
    pub fn shuffle<T>(&mut self, xs: &mut [T]) {
        for i in (1..xs.len()).rev() {
            let j = self.below(i + 1);
            xs.swap(i, j);
        }
    }

    /// `k` distinct indices from `0..n` (partial Fisher-Yates over a caller-provided scratch buffer,
    /// so RANSAC loops do not allocate). `scratch` is resized to `n` on first use.
    pub fn sample_distinct(
        &mut self,
        n: usize,
        k: usize,
        scratch: &mut Vec<usize>,
        out: &mut Vec<usize>,
    ) {
        debug_assert!(k <= n);
        if scratch.len() != n {
            scratch.clear();
            scratch.extend(0..n);
        }
        out.clear();
        for i in 0..k {
            let j = i + self.below(n - i);
            scratch.swap(i, j);
            out.push(scratch[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream() {
        let mut a = Rng::new(42);
        let mut b = Rng::new(42);
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
        assert_ne!(Rng::new(1).next_u64(), Rng::new(2).next_u64());
    }

    #[test]
    fn uniform_in_range_and_mean() {
        let mut r = Rng::new(7);
        let n = 100_000;
        let mut s = 0.0;
        for _ in 0..n {
            let u = r.uniform();
            assert!((0.0..1.0).contains(&u));
            s += u;
        }
        assert!((s / n as f64 - 0.5).abs() < 0.01);
    }

    #[test]
    fn below_is_in_range_and_covers() {
        let mut r = Rng::new(3);
        let mut seen = [0usize; 7];
        for _ in 0..7000 {
            seen[r.below(7)] += 1;
        }
        assert!(seen.iter().all(|&c| c > 800 && c < 1200), "{seen:?}");
    }

    #[test]
    fn sample_distinct_gives_distinct() {
        let mut r = Rng::new(9);
        let (mut scratch, mut out) = (Vec::new(), Vec::new());
        for _ in 0..100 {
            r.sample_distinct(10, 4, &mut scratch, &mut out);
            let mut o = out.clone();
            o.sort();
            o.dedup();
            assert_eq!(o.len(), 4);
            assert!(o.iter().all(|&i| i < 10));
        }
    }

    #[test]
    fn fork_is_independent_of_draws() {
        let a = Rng::new(5);
        let mut b = Rng::new(5);
        let fa = a.fork(3);
        b.next_u64();
        let b2 = Rng::new(5);
        assert_eq!(fa, b2.fork(3));
        assert_ne!(a.fork(3), a.fork(4));
    }
}
