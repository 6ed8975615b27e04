//! The change detector's binary classifier (paper section 2.3): a small dense MLP with ReLU hidden
//! layers and a logistic output, fitted by full-batch Adam on cross-entropy with an L2 penalty, as
//! scikit-learn's `MLPClassifier` (which the public `roerich` library's detector uses). Written by
//! hand: the detector's data are tens of samples, so a framework would cost more than the
//! arithmetic. Generic over the float type: f32 is the fast path (AVX2/FMA loops when the CPU has
//! them, chosen at run time), f64 the reference it is tested against.

use super::detector::DetectorConfig;
use crate::rng::Rng;

/// The float types the classifier runs in.
pub trait Real:
    Copy
    + Default
    + PartialOrd
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
    + std::ops::AddAssign
    + std::ops::SubAssign
    + std::ops::MulAssign
    + std::ops::Neg<Output = Self>
    + Send
    + Sync
    + 'static
{
    const ZERO: Self;
    fn of(x: f64) -> Self;
    fn f64(self) -> f64;
    fn sqrt(self) -> Self;
    fn mul_add(self, a: Self, b: Self) -> Self;
}

impl Real for f32 {
    const ZERO: f32 = 0.0;
    fn of(x: f64) -> f32 {
        x as f32
    }
    fn f64(self) -> f64 {
        self as f64
    }
    fn sqrt(self) -> f32 {
        f32::sqrt(self)
    }
    #[inline(always)]
    fn mul_add(self, a: f32, b: f32) -> f32 {
        // a plain multiply-add (vectorises everywhere; fused where the compiler may)
        self * a + b
    }
}

impl Real for f64 {
    const ZERO: f64 = 0.0;
    fn of(x: f64) -> f64 {
        x
    }
    fn f64(self) -> f64 {
        self
    }
    fn sqrt(self) -> f64 {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn mul_add(self, a: f64, b: f64) -> f64 {
        self * a + b
    }
}

pub(crate) fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// The classifier: per layer, weights `[fan_in * fan_out]` (row-major by input) and biases.
pub struct Mlp<T> {
    w: Vec<Vec<T>>,
    b: Vec<Vec<T>>,
    dims: Vec<usize>,
}

impl<T: Real> Mlp<T> {
    /// Glorot-uniform initialisation as scikit-learn's (factor 2 for the logistic output layer);
    /// the draws are f64 (the same for every float type), rounded to `T`.
    pub fn new(dims: &[usize], rng: &mut Rng) -> Mlp<T> {
        let (mut w, mut b) = (Vec::new(), Vec::new());
        for (k, d) in dims.windows(2).enumerate() {
            let factor = if k + 2 == dims.len() { 2.0 } else { 6.0 };
            let bound = (factor / (d[0] + d[1]) as f64).sqrt();
            w.push(
                (0..d[0] * d[1])
                    .map(|_| T::of(rng.uniform_range(-bound, bound)))
                    .collect(),
            );
            b.push(
                (0..d[1])
                    .map(|_| T::of(rng.uniform_range(-bound, bound)))
                    .collect(),
            );
        }
        Mlp {
            w,
            b,
            dims: dims.to_vec(),
        }
    }

    /// Activations of every layer for `n` samples (row-major); the last holds the logits.
    #[inline(always)]
    fn forward(&self, x: &[T], n: usize) -> Vec<Vec<T>> {
        let mut acts = vec![x.to_vec()];
        let layers = self.w.len();
        for k in 0..layers {
            let (fi, fo) = (self.dims[k], self.dims[k + 1]);
            let mut z = vec![T::ZERO; n * fo];
            // Z = A W (A [n, fi], W [fi, fo], both row-major), then + b and ReLU
            matmul(
                n,
                fo,
                fi,
                &mut z,
                (&acts[k], fi as isize, 1),
                (&self.w[k], fo as isize, 1),
            );
            for zi in z.chunks_exact_mut(fo) {
                for (v, &b) in zi.iter_mut().zip(&self.b[k]) {
                    *v += b;
                    if k + 1 < layers && *v < T::ZERO {
                        *v = T::ZERO;
                    }
                }
            }
            acts.push(z);
        }
        acts
    }

    /// P(test window) for `n` samples.
    pub(crate) fn predict(&self, x: &[T], n: usize) -> Vec<f64> {
        self.forward(x, n)
            .pop()
            .unwrap()
            .iter()
            .map(|&z| sigmoid(z.f64()))
            .collect()
    }

    /// Full-batch Adam on mean binary cross-entropy + l2 / (2 n) * sum(W^2) (scikit-learn's loss),
    /// stopping early when the loss improves by less than 1e-4 for 10 iterations in a row.
    #[inline(always)]
    fn fit_impl(&mut self, x: &[T], y: &[T], cfg: &DetectorConfig) {
        let n = y.len();
        let layers = self.w.len();
        let mut adam_w: Vec<Adam<T>> = self.w.iter().map(|w| Adam::new(w.len())).collect();
        let mut adam_b: Vec<Adam<T>> = self.b.iter().map(|b| Adam::new(b.len())).collect();
        let (mut best, mut stall) = (f64::INFINITY, 0);
        for it in 1..=cfg.max_iter {
            let acts = self.forward(x, n);
            let (loss, mut delta) = self.loss_and_delta(&acts[layers], y, cfg.l2);
            for k in (0..layers).rev() {
                let (fi, fo) = (self.dims[k], self.dims[k + 1]);
                let a = &acts[k];
                // gW = A^T D + l2 / n W (A^T: A read with its strides swapped); gb = sum_rows D
                let mut gw = vec![T::ZERO; fi * fo];
                matmul(fi, fo, n, &mut gw, (a, 1, fi as isize), (&delta, fo as isize, 1));
                let decay = T::of(cfg.l2 / n as f64);
                for (g, &w) in gw.iter_mut().zip(&self.w[k]) {
                    *g += decay * w;
                }
                let mut gb = vec![T::ZERO; fo];
                for d in delta.chunks_exact(fo) {
                    for (g, &dv) in gb.iter_mut().zip(d) {
                        *g += dv;
                    }
                }
                if k > 0 {
                    // D_prev = (D W^T) * [A > 0] (W^T: W read with its strides swapped)
                    let mut prev = vec![T::ZERO; n * fi];
                    matmul(
                        n,
                        fi,
                        fo,
                        &mut prev,
                        (&delta, fo as isize, 1),
                        (&self.w[k], 1, fo as isize),
                    );
                    for (p, &av) in prev.iter_mut().zip(a) {
                        if av <= T::ZERO {
                            *p = T::ZERO;
                        }
                    }
                    delta = prev;
                }
                let lr = cfg.lr;
                adam_w[k].step(&mut self.w[k], &gw, lr, it);
                adam_b[k].step(&mut self.b[k], &gb, lr, it);
            }
            if loss > best - 1e-4 {
                stall += 1;
                if stall >= 10 {
                    break;
                }
            } else {
                stall = 0;
            }
            best = best.min(loss);
        }
    }

    /// The loss (in f64) and d loss / d logit = (p - y) / n.
    #[inline(always)]
    fn loss_and_delta(&self, logits: &[T], y: &[T], l2: f64) -> (f64, Vec<T>) {
        let n = y.len();
        let mut loss = 0.0;
        let delta = logits
            .iter()
            .zip(y)
            .map(|(&z, &t)| {
                let p = sigmoid(z.f64()).clamp(1e-10, 1.0 - 1e-10);
                let t = t.f64();
                loss -= t * p.ln() + (1.0 - t) * (1.0 - p).ln();
                T::of((p - t) / n as f64)
            })
            .collect();
        let sq: f64 = self.w.iter().map(|w| sum_of_squares(w)).sum();
        (loss / n as f64 + 0.5 * l2 * sq / n as f64, delta)
    }
}

/// Adam's moments for one parameter array (scikit-learn's betas 0.9, 0.999 and epsilon 1e-8).
struct Adam<T> {
    m: Vec<T>,
    v: Vec<T>,
}

impl<T: Real> Adam<T> {
    fn new(len: usize) -> Adam<T> {
        Adam {
            m: vec![T::ZERO; len],
            v: vec![T::ZERO; len],
        }
    }

    /// p -= lr m_hat / (sqrt(v_hat) + eps), with m_hat = m / c1 and sqrt(v_hat) = sqrt(v) / sqrt(c2)
    /// folded into two constants (one division and one square root per parameter).
    #[inline(always)]
    fn step(&mut self, p: &mut [T], g: &[T], lr: f64, it: usize) {
        let (b1, b2, eps, one) = (T::of(0.9), T::of(0.999), T::of(1e-8), T::of(1.0));
        let step = T::of(lr / (1.0 - 0.9f64.powi(it as i32)));
        let inv_sqrt_c2 = T::of(1.0 / (1.0 - 0.999f64.powi(it as i32)).sqrt());
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(self.m.iter_mut()).zip(self.v.iter_mut()) {
            *m = b1 * *m + (one - b1) * g;
            *v = b2 * *v + (one - b2) * g * g;
            *p -= step * *m / (v.sqrt() * inv_sqrt_c2 + eps);
        }
    }
}

/// sum(w^2), in eight lanes of T (so it vectorises), added up in f64.
#[inline(always)]
fn sum_of_squares<T: Real>(w: &[T]) -> f64 {
    let mut lanes = [T::ZERO; 8];
    let chunks = w.chunks_exact(8);
    let rest: f64 = chunks.remainder().iter().map(|&x| (x * x).f64()).sum();
    for c in chunks {
        for (l, &x) in lanes.iter_mut().zip(c) {
            *l += x * x;
        }
    }
    lanes.iter().map(|l| l.f64()).sum::<f64>() + rest
}

/// `dst = lhs rhs` for `dst` row-major `[m, n]`; `lhs` (`[m, k]`) and `rhs` (`[k, n]`) are given
/// with their (row stride, column stride), so a transpose is a swap of strides.
#[inline(always)]
fn matmul<T: Real>(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [T],
    lhs: (&[T], isize, isize),
    rhs: (&[T], isize, isize),
) {
    let last = |rows: usize, cols: usize, rs: isize, cs: isize| {
        (rows.max(1) - 1) as isize * rs + (cols.max(1) - 1) as isize * cs
    };
    assert!(dst.len() >= m * n && m * n > 0);
    assert!(last(m, k, lhs.1, lhs.2) < lhs.0.len() as isize);
    assert!(last(k, n, rhs.1, rhs.2) < rhs.0.len() as isize);
    // SAFETY: every index the strides reach is inside its slice (checked above), and dst does
    // not alias the inputs (a &mut borrow).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            lhs.0.as_ptr(),
            lhs.2,
            lhs.1,
            rhs.0.as_ptr(),
            rhs.2,
            rhs.1,
            T::ZERO,
            T::of(1.0),
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

impl Mlp<f64> {
    /// The f64 reference fit.
    pub fn fit(&mut self, x: &[f64], y: &[f64], cfg: &DetectorConfig) {
        self.fit_impl(x, y, cfg)
    }
}

impl Mlp<f32> {
    /// The fast fit: AVX2 + FMA loops where the CPU has them (checked at run time), else the
    /// baseline build's.
    pub fn fit(&mut self, x: &[f32], y: &[f32], cfg: &DetectorConfig) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports the features the function is compiled for (checked above).
            unsafe { self.fit_avx2(x, y, cfg) };
            return;
        }
        self.fit_impl(x, y, cfg)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn fit_avx2(&mut self, x: &[f32], y: &[f32], cfg: &DetectorConfig) {
        self.fit_impl(x, y, cfg)
    }
}
