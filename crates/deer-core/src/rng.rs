//! A small, seedable, serialisable random number generator (xoshiro256++ seeded through SplitMix64).
//!
//! Each env copy, sampler and policy owns one stream, derived from `(seed, stream)`, so results do not
//! depend on how work is spread over threads, and the whole state is four `u64`s for checkpoints.

use serde::{Deserialize, Serialize};

/// The random streams of a run: each consumer derives its generator from `(seed, stream id)`.
pub mod streams {
    /// `deer collect`'s random policy.
    pub const COLLECT: u64 = 2;
    /// Exploration actions (random warm-up and the policy's noise).
    pub const ACT: u64 = 3;
    /// The sampler's draws.
    pub const SAMPLE: u64 = 4;
    /// The agent's update noise (SAC's actor and temperature steps).
    pub const UPDATE: u64 = 5;
    /// Evaluation episodes' resets (xored with the step).
    pub const EVAL: u64 = 0xE7A1;
    /// The change detector's splits and classifier initialisations.
    pub const DETECTOR: u64 = 0xDE7E;
    /// The block bootstrap of the detector's threshold calibration (`deer detect --null-steps`).
    pub const DETECTOR_NULL: u64 = 0xDE7F;
    /// Env copy `i`'s resets: `ENV + i`.
    pub const ENV: u64 = 0x1000;
}

#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Rng {
    s: [u64; 4],
}

/// SplitMix64 step: the seeding function recommended by the xoshiro authors.
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Rng {
    /// A generator for `stream` of experiment `seed` (streams of one seed are independent).
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut sm = seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03);
        let s = [
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
        ];
        Rng { s }
    }

    /// The generator's whole state (for checkpoints).
    pub fn state(&self) -> [u64; 4] {
        self.s
    }
    pub fn from_state(s: [u64; 4]) -> Rng {
        Rng { s }
    }

    /// Next 64 random bits (xoshiro256++).
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [low, high).
    pub fn uniform_range(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.uniform()
    }

    /// Uniform integer in [0, n) (Lemire's multiply-shift, unbiased by rejection).
    pub fn below(&mut self, n: u64) -> u64 {
        assert!(n > 0, "Rng::below(0)");
        loop {
            let x = self.next_u64();
            let m = (x as u128) * (n as u128);
            let low = m as u64;
            if low >= n.wrapping_neg() % n {
                return (m >> 64) as u64;
            }
        }
    }

    /// Standard normal (Box-Muller; one of the pair is used, so the state stays a plain array).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // (0, 1]
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// PCG's output permutation as a 32-bit hash (Jarzynski and Olano, "Hash Functions for GPU
/// Rendering", JCGT 2020): the same integer arithmetic in Rust and in WGSL.
pub fn pcg_hash(v: u32) -> u32 {
    let state = v.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277_803_737);
    (word >> 22) ^ word
}

/// Counter-based noise for the TD target: a standard normal that is a pure function of the run's
/// seed, a transition's insertion id, the gradient-step key and the action dimension, so a
/// whole-buffer priority recomputation (CPU or WGSL) reproduces the noise the critic's batch target
/// saw at that step. Box-Muller in f32 from two 24-bit uniforms in (0, 1].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TargetNoise {
    /// `pcg_hash` of the run seed and the step key, folded once per batch.
    base: u32,
}

impl TargetNoise {
    /// The noise of gradient step `step` (with `batch`, the batch's index within the update) of a
    /// run seeded `seed`.
    pub fn new(seed: u64, step: u64, batch: u32) -> TargetNoise {
        let key = step.wrapping_mul(4).wrapping_add(batch as u64);
        let h = pcg_hash((seed as u32) ^ pcg_hash((seed >> 32) as u32));
        let h = pcg_hash(h ^ key as u32);
        TargetNoise {
            base: pcg_hash(h ^ pcg_hash((key >> 32) as u32)),
        }
    }

    /// The 32-bit word the WGSL refresh starts from (it repeats `normal` in shader code).
    pub fn base(&self) -> u32 {
        self.base
    }

    /// The standard normal for transition `id`, action dimension `j`.
    pub fn normal(&self, id: u64, j: u32) -> f32 {
        let row = pcg_hash(self.base ^ pcg_hash(id as u32 ^ pcg_hash((id >> 32) as u32)));
        let u = |k: u32| ((pcg_hash(row ^ pcg_hash(2 * j + k)) >> 8) + 1) as f32 * (1.0 / 16_777_216.0);
        (-2.0 * u(0).ln()).sqrt() * (std::f32::consts::TAU * u(1)).cos()
    }

    /// `rows x dims` normals, row-major, for the transitions `ids`.
    pub fn normals(&self, ids: &[u64], dims: usize) -> Vec<f32> {
        ids.iter()
            .flat_map(|&id| (0..dims as u32).map(move |j| self.normal(id, j)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xoshiro256pp_matches_reference_sequence() {
        // Reference: the C implementation (prng.di.unimi.it/xoshiro256plusplus.c) from state [1, 2, 3, 4].
        let mut r = Rng { s: [1, 2, 3, 4] };
        let got: Vec<u64> = (0..4).map(|_| r.next_u64()).collect();
        assert_eq!(got, vec![41943041, 58720359, 3588806011781223, 3591011842654386]);
    }

    #[test]
    fn streams_differ_and_repeat() {
        let a: Vec<u64> = {
            let mut r = Rng::new(7, 0);
            (0..8).map(|_| r.next_u64()).collect()
        };
        let b: Vec<u64> = {
            let mut r = Rng::new(7, 1);
            (0..8).map(|_| r.next_u64()).collect()
        };
        let a2: Vec<u64> = {
            let mut r = Rng::new(7, 0);
            (0..8).map(|_| r.next_u64()).collect()
        };
        assert_ne!(a, b);
        assert_eq!(a, a2);
    }

    #[test]
    fn uniform_and_normal_moments() {
        let mut r = Rng::new(1, 2);
        let n = 200_000;
        let u: Vec<f64> = (0..n).map(|_| r.uniform()).collect();
        let mean = u.iter().sum::<f64>() / n as f64;
        let var = u.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            (mean - 0.5).abs() < 0.005 && (var - 1.0 / 12.0).abs() < 0.002,
            "{mean} {var}"
        );
        assert!(u.iter().all(|&x| (0.0..1.0).contains(&x)));
        let z: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = z.iter().sum::<f64>() / n as f64;
        let var = z.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01 && (var - 1.0).abs() < 0.02, "{mean} {var}");
    }

    #[test]
    fn below_is_uniform() {
        let mut r = Rng::new(3, 0);
        let mut counts = [0u32; 7];
        for _ in 0..70_000 {
            counts[r.below(7) as usize] += 1;
        }
        // chi-square with 6 degrees of freedom; 22.46 is the 0.999 quantile
        let chi2: f64 = counts
            .iter()
            .map(|&c| (c as f64 - 10_000.0).powi(2) / 10_000.0)
            .sum();
        assert!(chi2 < 22.46, "{counts:?}");
    }

    #[test]
    fn target_noise_is_standard_normal_and_a_pure_function_of_its_key() {
        let a = TargetNoise::new(7, 1234, 0);
        assert_eq!(a, TargetNoise::new(7, 1234, 0));
        assert_ne!(a, TargetNoise::new(7, 1235, 0));
        assert_ne!(a, TargetNoise::new(8, 1234, 0));
        assert_ne!(a, TargetNoise::new(7, 1234, 1));
        let ids: Vec<u64> = (0..50_000u64).map(|i| i * 3 + (1 << 33)).collect();
        let z = a.normals(&ids, 2);
        assert_eq!(z[2 * 17 + 1], a.normal(ids[17], 1));
        let n = z.len() as f64;
        let mean = z.iter().map(|&x| x as f64).sum::<f64>() / n;
        let var = z.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
        assert!(mean.abs() < 0.02 && (var - 1.0).abs() < 0.03, "{mean} {var}");
        let tail = z.iter().filter(|&&x| x.abs() > 1.96).count() as f64 / n;
        assert!((tail - 0.05).abs() < 0.005, "{tail}");
        // dims, neighbouring ids and neighbouring steps are uncorrelated
        let corr = |x: &[f32], y: &[f32]| {
            x.iter().zip(y).map(|(&a, &b)| (a * b) as f64).sum::<f64>() / x.len() as f64
        };
        let (d0, d1): (Vec<f32>, Vec<f32>) = z.chunks(2).map(|p| (p[0], p[1])).unzip();
        assert!(corr(&d0, &d1).abs() < 0.02);
        assert!(corr(&d0[..d0.len() - 1], &d0[1..]).abs() < 0.02);
        let b = TargetNoise::new(7, 1235, 0).normals(&ids, 2);
        assert!(corr(&z, &b).abs() < 0.02);
    }
}
