//! The recency samplers and DEER's timing control against their definitions: Truncated Geometric
//! replay's drawn positions against its pmf (chi-square) and its inverse CDF against the summed pmf
//! in float64; ERE's windows against Wang and Ross's c_k = max(N eta^(k 1000 / K), c_min) and the
//! step-to-k mapping; the timing control's post-change count round(n q), uniformity inside each
//! part, Eq. 18's weights in float64 and its refusals; every one resumes exactly.

use deer_core::checkpoint::{Reader, Writer};
use deer_core::replay::sampler::ere::{EreConfig, ere_k, ere_window};
use deer_core::replay::sampler::geom::{GeomConfig, geom_pmf, geom_position};
use deer_core::replay::sampler::{new as new_sampler, share_control};
use deer_core::replay::{ReplayBuffer, ReplayConfig, Sampler, SamplerKind, ShareRow};
use deer_core::rng::Rng;

/// Chi-square statistic of observed counts against expected probabilities.
fn chi2(counts: &[u64], probs: &[f64]) -> f64 {
    let n: u64 = counts.iter().sum();
    counts
        .iter()
        .zip(probs)
        .map(|(&c, &p)| (c as f64 - n as f64 * p).powi(2) / (n as f64 * p))
        .sum()
}

/// 19 degrees of freedom, the 0.999 quantile.
const CHI2_19: f64 = 43.82;

/// A buffer of `n` one-dimensional transitions inserted at global steps 1..=n.
fn filled(capacity: usize, n: usize, sampler: &mut dyn Sampler) -> ReplayBuffer {
    let mut b = ReplayBuffer::new(capacity, 1, 1).unwrap();
    for i in 0..n {
        push(&mut b, sampler);
        let _ = i;
    }
    b
}

/// One more transition, at the next global step.
fn push(b: &mut ReplayBuffer, sampler: &mut dyn Sampler) {
    let t = b.inserted() + 1;
    let x = t as f32;
    let ids = b.push_batch(&[x], &[x], &[x], &[x], &[false], &[0], t).unwrap();
    sampler.on_insert(b, ids).unwrap();
}

fn cfg(kind: SamplerKind, capacity: usize) -> ReplayConfig {
    ReplayConfig {
        capacity,
        sampler: kind,
        ..ReplayConfig::default()
    }
}

/// The drawn positions (oldest 0) of `rounds` batches of `batch`.
fn positions(s: &mut dyn Sampler, b: &ReplayBuffer, batch: usize, rounds: usize, rng: &mut Rng) -> Vec<u64> {
    let oldest = b.inserted() - b.len() as u64;
    (0..rounds)
        .flat_map(|_| s.sample(b, batch, 0.5, rng).unwrap().remove(0).sample.ids)
        .map(|id| id - oldest)
        .collect()
}

#[test]
fn geom_draws_follow_its_pmf_by_chi_square() {
    let (cap, held, alpha) = (2000, 1500, 8.0);
    let mut c = cfg(SamplerKind::Geom, cap);
    c.sections.set(GeomConfig { alpha });
    let mut s = new_sampler(&c).unwrap();
    let b = filled(cap, held, s.as_mut());
    let k = alpha / cap as f64;
    let pos = positions(s.as_mut(), &b, 256, 800, &mut Rng::new(3, 9));
    // 20 bins of 75 positions, each bin's probability the summed pmf (float64)
    let mut counts = vec![0u64; 20];
    pos.iter().for_each(|&p| counts[p as usize / 75] += 1);
    let probs: Vec<f64> = (0..20)
        .map(|j| (j * 75..(j + 1) * 75).map(|i| geom_pmf(i, held, k)).sum())
        .collect();
    let x = chi2(&counts, &probs);
    assert!(x < CHI2_19, "chi-square {x} (19 dof, 0.999 quantile {CHI2_19})");
    // the newest is drawn, at 2^(k (n - 1)) times the oldest's rate
    assert!(pos.contains(&(held as u64 - 1)) && pos.contains(&0));
    // unit weights, no priority feedback
    let tb = s.sample(&b, 8, 0.5, &mut Rng::new(1, 1)).unwrap().remove(0);
    assert!(tb.sample.weights.iter().all(|&w| w == 1.0) && !tb.update_priorities);
}

#[test]
fn geom_inverts_the_summed_pmf_and_matches_the_issue_figures() {
    let (n, k) = (5000usize, 16.0 / 6000.0);
    let pmf: Vec<f64> = (0..n).map(|i| geom_pmf(i, n, k)).collect();
    assert!((pmf.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    let mut cdf = 0.0;
    for (i, p) in pmf.iter().enumerate() {
        let lo = cdf;
        cdf += p;
        if i % 97 == 0 || i == n - 1 {
            // just inside position i's CDF interval at both ends
            assert_eq!(geom_position(lo + p * 1e-6, n, k), i, "lower end of {i}");
            assert_eq!(
                geom_position((cdf - p * 1e-6).min(1.0 - 1e-16), n, k),
                i,
                "upper end of {i}"
            );
        }
    }
    assert_eq!(geom_position(0.0, n, k), 0);
    assert_eq!(geom_position(0.999_999_999_999, n, k), n - 1);
    // alpha 0 is uniform
    assert!((geom_pmf(17, 100, 0.0) - 0.01).abs() < 1e-15);
    // at 180 000 held of 200 000, alpha 2 / 4 / 8 / 16 put 26 / 37 / 57 / 81 % on the last 30 000
    for (alpha, want) in [(2.0, 0.26), (4.0, 0.37), (8.0, 0.57), (16.0, 0.81)] {
        let k = alpha / 200_000.0;
        let last: f64 = (150_000..180_000).map(|i| geom_pmf(i, 180_000, k)).sum();
        assert!((last - want).abs() < 0.01, "alpha {alpha}: {last}");
    }
}

#[test]
fn geom_and_ere_settings_are_checked_by_name() {
    for (sampler, edit, field) in [
        (
            SamplerKind::Geom,
            (|c: &mut ReplayConfig| c.sections.set(GeomConfig { alpha: -1.0 })) as fn(&mut ReplayConfig),
            "replay.geom.alpha",
        ),
        (
            SamplerKind::Geom,
            |c| c.sections.set(GeomConfig { alpha: f64::NAN }),
            "replay.geom.alpha",
        ),
        (
            SamplerKind::Ere,
            |c| {
                c.sections.set(EreConfig {
                    eta: 1.5,
                    ..EreConfig::default()
                })
            },
            "replay.ere.eta",
        ),
        (
            SamplerKind::Ere,
            |c| {
                c.sections.set(EreConfig {
                    c_min: 0,
                    ..EreConfig::default()
                })
            },
            "replay.ere.c_min",
        ),
        (
            SamplerKind::Ere,
            |c| {
                c.sections.set(EreConfig {
                    horizon: 0,
                    ..EreConfig::default()
                })
            },
            "replay.ere.horizon",
        ),
        (SamplerKind::DeerShare, |_| {}, "replay.share.from"),
    ] {
        let mut c = cfg(sampler, 100);
        edit(&mut c);
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains(field), "{field}: {e}");
    }
}

#[test]
fn ere_windows_follow_wang_and_ross_and_k_counts_the_episode_steps() {
    let (n, eta, c_min, horizon) = (20_000usize, 0.996f64, 500usize, 1000u64);
    // c_k = max(N eta^(k 1000 / K), c_min), written out here from the paper
    for k in [1u64, 2, 10, 250, 500, 999, 1000] {
        let want = ((n as f64 * eta.powf(k as f64)) as usize).max(c_min);
        assert_eq!(ere_window(k, horizon, n, eta, c_min), want, "k = {k}");
    }
    // K = 500: the same window at half the k
    assert_eq!(
        ere_window(250, 500, n, eta, c_min),
        ere_window(500, 1000, n, eta, c_min)
    );
    // k is the update's index within a 1000-step episode that began at a multiple of 1000 (+1)
    for start in [0u64, 1000, 149_000] {
        for j in [1u64, 2, 500, 1000] {
            assert_eq!(ere_k(start + j, horizon), j);
        }
    }
    // draws lie in the newest c_k and are uniform there
    let mut c = cfg(SamplerKind::Ere, n);
    c.sections.set(EreConfig { eta, c_min, horizon });
    let mut s = new_sampler(&c).unwrap();
    let b = filled(n, 15_000, s.as_mut()); // newest at step 15 000: k = 1000, c = max(366, 500)
    let pos = positions(s.as_mut(), &b, 256, 400, &mut Rng::new(5, 5));
    let lo = 15_000 - 500;
    assert!(pos.iter().all(|&p| p >= lo), "a draw older than the window");
    let mut counts = vec![0u64; 20];
    pos.iter().for_each(|&p| counts[(p - lo) as usize / 25] += 1);
    let x = chi2(&counts, &[0.05; 20]);
    assert!(x < CHI2_19, "chi-square {x} inside the window");
    // one step on, a new episode's first update: the window is min(N eta, held)
    let mut b = b;
    push(&mut b, s.as_mut());
    let pos = positions(s.as_mut(), &b, 256, 200, &mut Rng::new(6, 6));
    assert!(
        pos.iter().any(|&p| p < 1000),
        "the first update of an episode draws from the whole buffer"
    );
}

/// A trace of DEER's shares for updates following steps `steps`, boundary `b`.
fn trace(steps: std::ops::RangeInclusive<u64>, b: u64, batch: u32) -> Vec<ShareRow> {
    steps
        .map(|t| ShareRow {
            step: t,
            batch,
            boundary: b,
            q: ((t % 7) as f64 / 7.0 * 0.9).min(1.0),
            post: 0,
        })
        .collect()
}

fn share_cfg(capacity: usize) -> ReplayConfig {
    let mut c = cfg(SamplerKind::DeerShare, capacity);
    c.sections.set(deer_core::replay::sampler::share::ShareConfig {
        from: "deer-run".into(),
    });
    c.per.beta_start = 0.4;
    c.per.beta_end = 0.4;
    c
}

#[test]
fn the_timing_control_draws_round_n_q_after_the_boundary_uniform_inside_each_part() {
    let (cap, batch, b) = (4000, 256usize, 1000u64);
    let c = share_cfg(cap);
    let rows = trace(1001..=1400, b, batch as u32);
    let mut s = share_control(&c, rows.clone()).unwrap();
    // before the trace's first row: uniform over everything, unit weights
    let mut buf = filled(cap, 1000, s.as_mut());
    let mut rng = Rng::new(7, 7);
    let tb = s.sample(&buf, batch, 0.5, &mut rng).unwrap().remove(0);
    assert!(tb.sample.weights.iter().all(|&w| w == 1.0));
    let mut pre_counts = vec![0u64; 20];
    for row in &rows {
        push(&mut buf, s.as_mut());
        let tb = s.sample(&buf, batch, 0.5, &mut rng).unwrap().remove(0);
        let post = tb
            .sample
            .ids
            .iter()
            .filter(|&&id| buf.step[buf.slot_of(id)] > b)
            .count();
        assert_eq!(post, (batch as f64 * row.q).round() as usize, "step {}", row.step);
        // Eq. 18 in float64 from its own probabilities, batch normalisation
        let n_post = buf.inserted() - b;
        let share = post as f64 / batch as f64;
        let p: Vec<f64> = (tb.sample.ids.iter())
            .map(|&id| match buf.step[buf.slot_of(id)] > b {
                true => share / n_post as f64,
                false => (1.0 - share) / b as f64,
            })
            .collect();
        let p_min = p.iter().copied().fold(f64::INFINITY, f64::min);
        for (w, p) in tb.sample.weights.iter().zip(&p) {
            let want = (p / p_min).powf(-0.4);
            assert!(
                (*w as f64 - want).abs() < 1e-6 * want.max(1.0),
                "{w} against {want}"
            );
        }
        for &id in &tb.sample.ids {
            if buf.step[buf.slot_of(id)] <= b {
                pre_counts[(id as usize) / 50] += 1;
            }
        }
    }
    let x = chi2(&pre_counts, &[0.05; 20]);
    assert!(x < CHI2_19, "chi-square {x} inside the pre-change part");
    // past the trace's end: refused
    push(&mut buf, s.as_mut());
    let e = s.sample(&buf, batch, 0.5, &mut rng).unwrap_err().to_string();
    assert!(e.contains("ends at step 1400"), "{e}");
}

#[test]
fn the_timing_control_refuses_another_runs_trace() {
    let c = share_cfg(4000);
    let mut rng = Rng::new(1, 2);
    // a trace whose updates follow other steps
    let mut s = share_control(&c, trace(1001..=1100, 1000, 64)).unwrap();
    let mut buf = filled(4000, 1000, s.as_mut());
    push(&mut buf, s.as_mut());
    push(&mut buf, s.as_mut());
    let e = s.sample(&buf, 64, 0.5, &mut rng).unwrap_err().to_string();
    assert!(e.contains("another run's"), "{e}");
    // another batch size
    let mut s = share_control(&c, trace(1001..=1100, 1000, 64)).unwrap();
    let mut buf = filled(4000, 1000, s.as_mut());
    push(&mut buf, s.as_mut());
    let e = s.sample(&buf, 32, 0.5, &mut rng).unwrap_err().to_string();
    assert!(e.contains("agent.batch_size"), "{e}");
    // a share outside [0, 1], rows out of order
    let mut bad = trace(1001..=1010, 1000, 64);
    bad[3].q = 1.5;
    assert!(share_control(&c, bad).is_err());
    let mut bad = trace(1001..=1010, 1000, 64);
    bad.swap(2, 5);
    assert!(share_control(&c, bad).is_err());
    // deer-share has no build from its settings alone
    assert!(new_sampler(&c).is_err());
}

/// Draw, save, draw on; a sampler restored from the save draws the same as the one that went on.
fn resumes_exactly(mut make: impl FnMut() -> Box<dyn Sampler>, held: usize, batch: usize) {
    let mut a = make();
    let mut buf = filled(3000, held, a.as_mut());
    let mut rng = Rng::new(11, 4);
    for _ in 0..5 {
        push(&mut buf, a.as_mut());
        a.sample(&buf, batch, 0.3, &mut rng).unwrap();
    }
    let mut w = Writer::new();
    a.save(&mut w, "sampler");
    let r = Reader::from_bytes("test", &w.to_bytes()).unwrap();
    let mut b = make();
    b.load(&r, "sampler").unwrap();
    let mut rng_b = Rng::from_state(rng.state());
    for _ in 0..5 {
        push(&mut buf, a.as_mut());
        let x = a.sample(&buf, batch, 0.3, &mut rng).unwrap();
        let y = b.sample(&buf, batch, 0.3, &mut rng_b).unwrap();
        assert_eq!(x, y);
    }
}

#[test]
fn geom_ere_and_the_timing_control_resume_exactly() {
    let g = cfg(SamplerKind::Geom, 3000);
    resumes_exactly(|| new_sampler(&g).unwrap(), 1500, 64);
    let mut e = cfg(SamplerKind::Ere, 3000);
    e.sections.set(EreConfig {
        c_min: 100,
        horizon: 7,
        ..EreConfig::default()
    });
    resumes_exactly(|| new_sampler(&e).unwrap(), 1500, 64);
    let c = share_cfg(3000);
    let rows = trace(1501..=1510, 1000, 64);
    resumes_exactly(|| share_control(&c, rows.clone()).unwrap(), 1500, 64);
}
