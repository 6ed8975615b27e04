//! The paired statistics of Table 4 beside the bootstrap interval: Student's t interval of a mean
//! difference, the exact sign-flip (randomisation) p-value of paired differences, and Holm's
//! step-down adjustment over a family of tests.

use crate::rng::Rng;

/// ln Gamma(x) for x > 0 (Lanczos, g = 7, nine coefficients: about 15 digits).
fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // reflection: Gamma(x) Gamma(1 - x) = pi / sin(pi x)
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let t = x + 7.5;
    let s = G[1..]
        .iter()
        .enumerate()
        .fold(G[0], |s, (i, g)| s + g / (x + i as f64 + 1.0));
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + s.ln()
}

/// The continued fraction of the regularised incomplete beta function (modified Lentz).
fn beta_fraction(a: f64, b: f64, x: f64) -> f64 {
    let tiny = 1e-300;
    let (mut c, mut d) = (1.0, 1.0 - (a + b) * x / (a + 1.0));
    d = 1.0 / if d.abs() < tiny { tiny } else { d };
    let mut h = d;
    for m in 1..300 {
        let m = m as f64;
        for num in [
            m * (b - m) * x / ((a + 2.0 * m - 1.0) * (a + 2.0 * m)),
            -(a + m) * (a + b + m) * x / ((a + 2.0 * m) * (a + 2.0 * m + 1.0)),
        ] {
            d = 1.0 + num * d;
            d = 1.0 / if d.abs() < tiny { tiny } else { d };
            c = 1.0 + num / c;
            c = if c.abs() < tiny { tiny } else { c };
            h *= d * c;
        }
        if (d * c - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// I_x(a, b), the regularised incomplete beta function, for x in [0, 1].
fn incomplete_beta(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    if x < (a + 1.0) / (a + b + 2.0) {
        ln_front.exp() * beta_fraction(a, b, x) / a
    } else {
        1.0 - ln_front.exp() * beta_fraction(b, a, 1.0 - x) / b
    }
}

/// P(T <= t) for Student's t with `df` degrees of freedom.
pub fn t_cdf(t: f64, df: f64) -> f64 {
    let tail = 0.5 * incomplete_beta(df / 2.0, 0.5, df / (df + t * t));
    if t >= 0.0 { 1.0 - tail } else { tail }
}

/// The `p` quantile of Student's t with `df` degrees of freedom (p in (0, 1)), by bisection.
pub fn t_quantile(p: f64, df: f64) -> f64 {
    if p < 0.5 {
        return -t_quantile(1.0 - p, df);
    }
    let (mut lo, mut hi) = (0.0, 1.0);
    while t_cdf(hi, df) < p {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if t_cdf(mid, df) < p { lo = mid } else { hi = mid }
    }
    0.5 * (lo + hi)
}

/// The 95 % Student's t interval of the mean of paired differences `d` (at least two).
pub fn paired_t_interval(d: &[f64]) -> Option<(f64, f64)> {
    if d.len() < 2 {
        return None;
    }
    let (m, sd) = super::mean_std(d);
    let half = t_quantile(0.975, (d.len() - 1) as f64) * sd / (d.len() as f64).sqrt();
    Some((m - half, m + half))
}

/// The pairs a paired t test needs to find a true mean difference of the observed size with 80 %
/// power at the two-sided 5 % level (the normal approximation with Guenther's correction:
/// n = ((z_0.975 + z_0.8) sd / mean)^2 + z_0.975^2 / 2, rounded up); None for a zero difference.
pub fn pairs_for_power(d: &[f64]) -> Option<u64> {
    if d.len() < 2 {
        return None;
    }
    let (m, sd) = super::mean_std(d);
    if m == 0.0 {
        return None;
    }
    let (za, zb) = (1.959_964, 0.841_621);
    let n = ((za + zb) * sd / m).powi(2) + za * za / 2.0;
    Some(n.ceil().max(2.0) as u64)
}

/// Pairs at most this many are tested exactly (2^n sign assignments); more by 2^20 random ones.
const EXACT_UP_TO: usize = 20;

/// The two-sided sign-flip p-value of paired differences `d`: under the null that each pair's
/// difference is as likely negative as positive, the share of the 2^n sign assignments whose
/// |sum| is at least the observed one (exact up to 20 pairs; beyond, a Monte Carlo estimate).
pub fn sign_flip_p(d: &[f64]) -> Option<f64> {
    let n = d.len();
    if n == 0 {
        return None;
    }
    let observed = d.iter().sum::<f64>().abs();
    let scale: f64 = d.iter().map(|x| x.abs()).sum();
    let at_least = |s: f64| s.abs() >= observed - 1e-12 * scale;
    let sum_of = |signs: u64| -> f64 {
        d.iter()
            .enumerate()
            .map(|(i, x)| if signs >> i & 1 == 1 { -x } else { *x })
            .sum()
    };
    if n <= EXACT_UP_TO {
        let all = 1u64 << n;
        let hits = (0..all).filter(|&m| at_least(sum_of(m))).count();
        return Some(hits as f64 / all as f64);
    }
    let mut rng = Rng::new(n as u64, 0x5167);
    let draws = 1u64 << 20;
    let hits = (0..draws)
        .filter(|_| {
            let s: f64 = d.iter().map(|x| if rng.uniform() < 0.5 { -x } else { *x }).sum();
            at_least(s)
        })
        .count();
    Some((hits as f64 + 1.0) / (draws as f64 + 1.0))
}

/// Holm's step-down adjustment: the i-th smallest of m p-values becomes max over j <= i of
/// min(1, (m - j + 1) p_(j)); returned in the input's order.
pub fn holm(p: &[f64]) -> Vec<f64> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&a, &b| p[a].total_cmp(&p[b]));
    let mut out = vec![0.0; m];
    let mut running: f64 = 0.0;
    for (rank, &i) in order.iter().enumerate() {
        running = running.max(((m - rank) as f64 * p[i]).min(1.0));
        out[i] = running;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Student's t quantiles from the published table (NIST/SEMATECH e-Handbook of Statistical
    /// Methods, 1.3.6.7.2, "Critical values of the Student's t distribution").
    #[test]
    fn t_quantiles_match_the_published_table() {
        for (df, p, want) in [
            (1.0, 0.975, 12.706),
            (4.0, 0.975, 2.776),
            (9.0, 0.975, 2.262),
            (9.0, 0.95, 1.833),
            (19.0, 0.975, 2.093),
            (29.0, 0.975, 2.045),
            (100.0, 0.975, 1.984),
        ] {
            let got = t_quantile(p, df);
            assert!(
                (got - want).abs() < 6e-4,
                "t({p}, {df}) = {got}, the table {want}"
            );
        }
        assert!((t_cdf(0.0, 5.0) - 0.5).abs() < 1e-15);
    }

    /// Holm (1979) by hand: p = (0.01, 0.04, 0.03, 0.005), m = 4: sorted 0.005, 0.01, 0.03, 0.04
    /// times 4, 3, 2, 1 = 0.02, 0.03, 0.06, 0.04, made monotone: 0.02, 0.03, 0.06, 0.06.
    #[test]
    fn holm_steps_down_and_stays_monotone() {
        let got = holm(&[0.01, 0.04, 0.03, 0.005]);
        for (g, w) in got.iter().zip([0.03, 0.06, 0.06, 0.02]) {
            assert!((g - w).abs() < 1e-12, "{got:?}");
        }
        assert_eq!(holm(&[0.9, 0.8]), vec![1.0, 1.0]);
    }

    /// Guenther's approximation against G*Power's exact paired-t sample size for effect size
    /// d = mean / sd = 0.5 (80 % power, two-sided 5 %): 34 pairs.
    #[test]
    fn pairs_for_power_matches_the_exact_paired_t_size() {
        let d: Vec<f64> = (0..10)
            .map(|i| 1.0 + if i % 2 == 0 { 1.0 } else { -1.0 } * 2.0 * 0.9486833)
            .collect();
        let (m, sd) = crate::report::mean_std(&d);
        assert!((m / sd - 0.5).abs() < 1e-6, "{}", m / sd);
        assert_eq!(pairs_for_power(&d), Some(34));
    }

    /// By hand: the eight sums +-1 +-2 +-3 are 6, 4, 2, 0, 0, -2, -4, -6; two reach |6|.
    #[test]
    fn sign_flip_p_counts_the_assignments_at_least_as_extreme() {
        assert_eq!(sign_flip_p(&[1.0, 2.0, 3.0]), Some(0.25));
        assert_eq!(sign_flip_p(&[-1.0, -2.0, -3.0]), Some(0.25));
        // |sum| >= 2 of +-1 +-2 +-3: all but the two zeros
        assert_eq!(sign_flip_p(&[1.0, -2.0, 3.0]), Some(0.75));
        // ten positive differences: only all-plus and all-minus are as extreme
        assert_eq!(sign_flip_p(&[5.0; 10]), Some(2.0 / 1024.0));
        assert_eq!(sign_flip_p(&[]), None);
        // beyond the exact range, the Monte Carlo estimate is close to the exact tail
        let d: Vec<f64> = (0..24).map(|i| if i % 3 == 0 { -1.0 } else { 1.0 }).collect();
        let p = sign_flip_p(&d).unwrap();
        // the sum is 8: P(|sum of 24 random signs| >= 8) = 2 P(Bin(24, 1/2) >= 16) = 0.1516
        assert!((p - 0.1516).abs() < 0.003, "{p}");
    }
}
