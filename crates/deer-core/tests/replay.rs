//! Replay buffer, sum tree and samplers, tested against the failure modes public prioritised-replay
//! implementations have reported (float32 sum drift, an index past the end when the draw equals the
//! total, a running max stuck at its start value, batch and buffer IS normalisation swapped, a
//! priority written to a slot overwritten since it was sampled) and against naive O(n) references.

use deer_core::replay::IsNormalisation;
use deer_core::replay::sampler::{beta, is_weight, new as new_sampler};
use deer_core::replay::{CriticLoss, ReplayBuffer, ReplayConfig, Sampler, SamplerKind, SumTree};
use deer_core::rng::Rng;
use proptest::prelude::*;

fn cfg(kind: SamplerKind, capacity: usize) -> ReplayConfig {
    ReplayConfig {
        capacity,
        sampler: kind,
        ..ReplayConfig::default()
    }
}

/// A buffer of `n` one-dimensional transitions whose reward is their insertion id.
fn filled(capacity: usize, n: usize, sampler: &mut Box<dyn Sampler>) -> ReplayBuffer {
    let mut b = ReplayBuffer::new(capacity, 1, 1).unwrap();
    for i in 0..n {
        let x = i as f32;
        let ids = b
            .push_batch(&[x], &[x], &[x], &[x], &[false], &[0], i as u64)
            .unwrap();
        sampler.on_insert(&b, ids).unwrap();
    }
    b
}

/// Chi-square statistic of observed counts against expected probabilities.
fn chi2(counts: &[u64], probs: &[f64]) -> f64 {
    let n: u64 = counts.iter().sum();
    counts
        .iter()
        .zip(probs)
        .map(|(&c, &p)| (c as f64 - n as f64 * p).powi(2) / (n as f64 * p))
        .sum()
}

#[test]
fn per_frequencies_match_p_alpha_by_chi_square() {
    let n = 37; // not a power of two
    let mut s = new_sampler(&cfg(SamplerKind::Per, n)).unwrap();
    let b = filled(n, n, &mut s);
    let mut rng = Rng::new(1, 1);
    let td: Vec<f32> = (0..n).map(|_| rng.uniform_range(0.0, 5.0) as f32).collect();
    let ids: Vec<u64> = (0..n as u64).collect();
    assert_eq!(s.update(&b, &ids, &td).unwrap(), n);
    let alpha = 0.6;
    let p: Vec<f64> = td.iter().map(|&t| (t as f64 + 1e-6).powf(alpha)).collect();
    let total: f64 = p.iter().sum();
    let probs: Vec<f64> = p.iter().map(|x| x / total).collect();
    let mut counts = vec![0u64; n];
    for _ in 0..2000 {
        let batches = s.sample(&b, 32, 0.0, &mut rng).unwrap();
        for &slot in &batches[0].sample.slots {
            counts[slot] += 1;
        }
    }
    // 36 degrees of freedom: the 0.999 quantile is 67.99
    let x = chi2(&counts, &probs);
    assert!(x < 67.99, "chi-square {x}");
}

#[test]
fn no_zero_priority_leaf_after_a_million_random_updates() {
    let cap = 1000;
    let mut t = SumTree::new(cap).unwrap();
    t.set_used(cap);
    let mut rng = Rng::new(2, 2);
    let mut exact = vec![0.0f64; cap];
    for round in 0..10_000 {
        let idx: Vec<usize> = (0..100).map(|_| rng.below(cap as u64) as usize).collect();
        // a third of the updates set zero, the rest span 12 orders of magnitude
        let p: Vec<f64> = (0..100)
            .map(|_| {
                if rng.uniform() < 0.33 {
                    0.0
                } else {
                    10f64.powf(rng.uniform_range(-6.0, 6.0))
                }
            })
            .collect();
        t.set_batch(&idx, &p).unwrap();
        for (&i, &v) in idx.iter().zip(&p) {
            exact[i] = v;
        }
        if round % 1000 == 999 {
            let sum: f64 = exact.iter().sum();
            assert!(
                (t.total() - sum).abs() <= 1e-12 * sum,
                "root {} vs {sum}",
                t.total()
            );
        }
    }
    // sample at every extreme: zero, the total itself, just below it, and stratified draws
    let total = t.total();
    let mut us = vec![0.0, total, total * (1.0 - 1e-16), f64::MAX, -1.0];
    us.extend((0..100_000).map(|j| (j as f64 + rng.uniform()) * total / 100_000.0));
    let mut out = vec![0; us.len()];
    t.find_batch(&us, &mut out);
    for (&u, &k) in us.iter().zip(&out) {
        assert!(
            k < cap && exact[k] > 0.0,
            "u = {u} landed on leaf {k} of priority {}",
            exact[k]
        );
    }
    assert_eq!(t.min(), exact.iter().cloned().fold(f64::INFINITY, f64::min));
}

#[test]
fn prefix_equal_to_total_and_odd_capacities() {
    for cap in [1, 2, 3, 5, 7, 1000, 1023, 1025] {
        let mut t = SumTree::new(cap).unwrap();
        t.set_used(cap);
        let p: Vec<f64> = (0..cap).map(|i| (i % 3) as f64).collect();
        t.rebuild(&p).unwrap();
        if t.total() == 0.0 {
            continue;
        }
        let last = (0..cap).rev().find(|&i| p[i] > 0.0).unwrap();
        assert_eq!(t.find(t.total()), last, "capacity {cap}");
        assert!(t.find(0.0) == (0..cap).find(|&i| p[i] > 0.0).unwrap());
        // the boundary between two leaves belongs to the right one
        if cap >= 3 {
            assert_eq!(t.find(p[0] + p[1]), 2, "capacity {cap}");
        }
    }
}

#[test]
fn is_weights_equal_eq18_in_float64() {
    for norm in [
        IsNormalisation::Buffer,
        IsNormalisation::Batch,
        IsNormalisation::Mean,
    ] {
        is_weights_equal_eq18(norm);
    }
}

/// Eq. 18 with max_i w_i over the buffer or over the sampled batch, or (`mean`) divided by the
/// batch's mean weight instead.
fn is_weights_equal_eq18(norm: IsNormalisation) {
    let n = 50;
    let mut c = cfg(SamplerKind::Per, 64);
    c.per.is_normalisation = norm;
    let mut s = new_sampler(&c).unwrap();
    let b = filled(64, n, &mut s);
    let mut rng = Rng::new(3, 3);
    let td: Vec<f32> = (0..n).map(|_| rng.uniform_range(0.0, 3.0) as f32).collect();
    s.update(&b, &(0..n as u64).collect::<Vec<_>>(), &td).unwrap();
    let progress = 0.25;
    let beta = 0.4 + 0.6 * progress;
    // Eq. 17 and 18 by hand: P(k) = p_k^a / sum p^a; w_k = (N P(k))^-beta / max_i (N P(i))^-beta
    let pa: Vec<f64> = td.iter().map(|&t| (t as f64 + 1e-6).powf(0.6)).collect();
    let total: f64 = pa.iter().sum();
    let w: Vec<f64> = pa.iter().map(|p| (n as f64 * p / total).powf(-beta)).collect();
    let batches = s.sample(&b, 16, progress, &mut rng).unwrap();
    let smp = &batches[0].sample;
    let wmax = match norm {
        IsNormalisation::Buffer => w.iter().cloned().fold(0.0, f64::max),
        IsNormalisation::Batch => smp.slots.iter().map(|&k| w[k]).fold(0.0, f64::max),
        IsNormalisation::Mean => smp.slots.iter().map(|&k| w[k]).sum::<f64>() / smp.len() as f64,
    };
    if norm == IsNormalisation::Batch {
        assert!(smp.weights.contains(&1.0), "{:?}", smp.weights);
    }
    if norm == IsNormalisation::Mean {
        // the batch's weights average 1, and some exceed it (not the max normalisation)
        let mean = smp.weights.iter().map(|&x| x as f64).sum::<f64>() / smp.len() as f64;
        assert!((mean - 1.0).abs() < 1e-6, "mean weight {mean}");
        assert!(smp.weights.iter().any(|&x| x > 1.0), "{:?}", smp.weights);
        return;
    }
    for (&slot, &got) in smp.slots.iter().zip(&smp.weights) {
        let want = w[slot] / wmax;
        assert!(
            ((got as f64) - want).abs() <= 1e-6 * want,
            "slot {slot}: {got} vs {want}"
        );
    }
    assert!(smp.weights.iter().all(|&x| x > 0.0 && x <= 1.0));
    assert!((is_weight(2.0, 1.0, 0.5) - 2f64.powf(-0.5)).abs() < 1e-15);
}

#[test]
fn a_fixed_beta_does_not_anneal() {
    // beta_start = beta_end: the same weights for the same batch at the start and at the end
    let mut c = cfg(SamplerKind::Per, 64);
    (c.per.beta_start, c.per.beta_end) = (0.7, 0.7);
    let mut s = new_sampler(&c).unwrap();
    let b = filled(64, 50, &mut s);
    let td: Vec<f32> = (0..50).map(|k| 0.1 + 0.05 * k as f32).collect();
    s.update(&b, &(0..50).collect::<Vec<_>>(), &td).unwrap();
    for p in [0.0, 0.3, 1.0] {
        assert_eq!(beta(&c.per, p), 0.7);
    }
    let draw = |s: &mut Box<dyn Sampler>, progress| {
        s.sample(&b, 16, progress, &mut Rng::new(9, 9)).unwrap()[0]
            .sample
            .clone()
    };
    let (early, late) = (draw(&mut s, 0.0), draw(&mut s, 1.0));
    assert_eq!(early, late);
    // and the annealed default moves: the same draw weighs differently at the end
    let d = cfg(SamplerKind::Per, 64).per;
    assert!((beta(&d, 0.0) - 0.4).abs() < 1e-12 && (beta(&d, 1.0) - 1.0).abs() < 1e-12);
}

#[test]
fn new_transitions_get_the_current_max_priority() {
    let mut s = new_sampler(&cfg(SamplerKind::Per, 10)).unwrap();
    let b = filled(10, 4, &mut s);
    let t = s.priorities_ref().unwrap().tree();
    assert_eq!(t.get(0), 1.0); // nothing known yet: 1
    // all TD errors small: the max must follow them down, not stay stuck at 1 (the TorchRL bug)
    s.update(&b, &[0, 1, 2, 3], &[0.01, 0.02, 0.03, 0.04]).unwrap();
    let mut b = b;
    let ids = b
        .push_batch(&[9.0], &[9.0], &[9.0], &[9.0], &[false], &[0], 9)
        .unwrap();
    s.on_insert(&b, ids).unwrap();
    let want = (0.04f32 as f64 + 1e-6).powf(0.6);
    assert!(
        (s.priorities_ref().unwrap().tree().get(4) - want).abs() < 1e-12,
        "{}",
        s.priorities_ref().unwrap().tree().get(4)
    );
}

#[test]
fn wrap_around_and_stale_updates_are_dropped() {
    let mut s = new_sampler(&cfg(SamplerKind::Per, 5)).unwrap();
    let mut b = filled(5, 5, &mut s);
    let mut rng = Rng::new(4, 4);
    let batch = s.sample(&b, 5, 0.0, &mut rng).unwrap().remove(0).sample;
    // two more insertions overwrite ids 0 and 1 (slots 0 and 1)
    for i in 5..7 {
        let x = i as f32;
        let ids = b.push_batch(&[x], &[x], &[x], &[x], &[false], &[0], i).unwrap();
        s.on_insert(&b, ids).unwrap();
    }
    assert_eq!((b.id_at(0), b.id_at(1), b.id_at(2)), (5, 6, 2));
    assert_eq!(b.reward[0], 5.0);
    let before0 = s.priorities_ref().unwrap().tree().get(0);
    let applied = s.update(&b, &batch.ids, &vec![100.0; batch.len()]).unwrap();
    let stale = batch.ids.iter().filter(|&&id| id < 2).count();
    assert_eq!(applied, batch.len() - stale);
    if stale > 0 {
        assert_eq!(
            s.priorities_ref().unwrap().tree().get(0),
            before0,
            "slot 0 now holds id 5; its priority must not change"
        );
    }
    assert!(!b.holds(0) && !b.holds(1) && b.holds(2));
}

#[test]
fn cer_batches_contain_the_newest_transitions() {
    let mut s = new_sampler(&cfg(SamplerKind::Cer, 100)).unwrap();
    let mut b = filled(100, 50, &mut s);
    let mut rng = Rng::new(5, 5);
    let first = s.sample(&b, 32, 0.0, &mut rng).unwrap().remove(0).sample;
    // 50 new since the start, batch 32: the newest 32
    assert_eq!(first.ids[..], (18..50).collect::<Vec<u64>>()[..]);
    for step in 0..30u64 {
        // 4 env copies per step, then one sample
        let x = [step as f32; 4];
        let ids = b.push_batch(&x, &x, &x, &x, &[false; 4], &[0; 4], step).unwrap();
        s.on_insert(&b, ids.clone()).unwrap();
        let smp = s.sample(&b, 32, 0.0, &mut rng).unwrap().remove(0).sample;
        assert_eq!(smp.len(), 32);
        for id in ids {
            assert!(
                smp.ids.contains(&id),
                "step {step}: id {id} missing from the CER batch"
            );
        }
    }
    // wrapped by now (170 inserted into 100 slots): the newest still come through their slots
    let x = [7.0f32];
    let ids = b.push_batch(&x, &x, &x, &x, &[false], &[0], 99).unwrap();
    let smp = s.sample(&b, 8, 0.0, &mut rng).unwrap().remove(0).sample;
    assert_eq!(*smp.ids.last().unwrap(), ids.start);
    assert_eq!(*smp.slots.last().unwrap(), b.slot_of(ids.start));
}

#[test]
fn la3p_inverse_sampling_covers_the_filled_buffer_after_wrap() {
    let cap = 20;
    let mut s = new_sampler(&cfg(SamplerKind::La3p, cap)).unwrap();
    // 27 insertions: the write pointer is at slot 7, but all 20 slots are filled
    let b = filled(cap, 27, &mut s);
    let mut rng = Rng::new(6, 6);
    let ids: Vec<u64> = (0..cap).map(|slot| b.id_at(slot)).collect();
    let td: Vec<f32> = (0..cap).map(|i| 1.0 + i as f32).collect(); // priorities (1 + i)^0.4
    s.update(&b, &ids, &td).unwrap();
    let inv: Vec<f64> = td.iter().map(|&t| 1.0 / ((t as f64).powf(0.4) + 1e-6)).collect();
    let total: f64 = inv.iter().sum();
    let probs: Vec<f64> = inv.iter().map(|x| x / total).collect();
    let mut counts = vec![0u64; cap];
    for _ in 0..3000 {
        let batches = s.sample(&b, 16, 0.0, &mut rng).unwrap();
        assert_eq!(batches.len(), 3);
        assert_eq!(batches[0].critic_loss, Some(CriticLoss::Pal { alpha: 0.4 }));
        assert_eq!(batches[1].critic_loss, Some(CriticLoss::Huber));
        assert!(batches[2].critic_loss.is_none() && batches[2].train_actor && !batches[1].train_actor);
        assert_eq!(
            batches.iter().map(|b| b.sample.len()).collect::<Vec<_>>(),
            vec![8, 8, 8]
        );
        for &slot in &batches[2].sample.slots {
            counts[slot] += 1;
        }
    }
    assert!(
        counts[7..].iter().all(|&c| c > 0),
        "slots past the write pointer must be drawn: {counts:?}"
    );
    let x = chi2(&counts, &probs);
    assert!(x < 43.82, "chi-square {x} (19 dof, 0.999 quantile 43.82)");
    // LA3P clamps priorities at 1 before the exponent
    assert_eq!(
        deer_core::replay::sampler::la3p_leaf(&cfg(SamplerKind::La3p, cap).la3p, 0.3),
        1.0
    );
}

#[test]
fn bad_input_is_an_error_and_leaves_the_tree_intact() {
    let mut s = new_sampler(&cfg(SamplerKind::Per, 10)).unwrap();
    let empty = ReplayBuffer::new(10, 1, 1).unwrap();
    let mut rng = Rng::new(7, 7);
    assert!(
        s.sample(&empty, 4, 0.0, &mut rng)
            .unwrap_err()
            .to_string()
            .contains("empty")
    );
    let b = filled(10, 3, &mut s);
    assert!(
        s.sample(&b, 4, 0.0, &mut rng)
            .unwrap_err()
            .to_string()
            .contains("holding 3")
    );
    let total = s.priorities_ref().unwrap().tree().total();
    for bad in [f32::NAN, f32::INFINITY, -1.0] {
        assert!(s.update(&b, &[0, 1], &[0.5, bad]).is_err());
        assert_eq!(s.priorities_ref().unwrap().tree().total(), total);
    }
    assert!(
        new_sampler(&ReplayConfig {
            capacity: 0,
            ..ReplayConfig::default()
        })
        .is_err()
    );
    let mut c = cfg(SamplerKind::Per, 10);
    c.per.alpha = 1.5;
    assert!(
        new_sampler(&c)
            .err()
            .unwrap()
            .to_string()
            .contains("replay.per.alpha")
    );
}

/// A naive reference: priorities in a Vec, O(n) everything.
fn naive_find(p: &[f64], u: f64) -> usize {
    let total: f64 = p.iter().sum();
    let u = u.clamp(0.0, total);
    let mut acc = 0.0;
    for (i, &x) in p.iter().enumerate() {
        acc += x;
        if u < acc && x > 0.0 {
            return i;
        }
    }
    (0..p.len()).rev().find(|&i| p[i] > 0.0).unwrap_or(p.len() - 1)
}

#[derive(Debug, Clone)]
enum Op {
    Set(Vec<(usize, f64)>),
    Rebuild(Vec<f64>),
}

fn ops(cap: usize) -> impl Strategy<Value = Vec<Op>> {
    let value = prop_oneof![Just(0.0), 0.0f64..10.0, 1e-9f64..1e-6];
    let set = prop::collection::vec((0..cap, value.clone()), 1..20).prop_map(Op::Set);
    let rebuild = prop::collection::vec(value, cap).prop_map(Op::Rebuild);
    prop::collection::vec(prop_oneof![4 => set, 1 => rebuild], 1..30)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]
    #[test]
    fn sum_tree_agrees_with_a_naive_reference(cap in 1usize..70, seq in ops(70), qs in prop::collection::vec(0.0f64..1.0, 20)) {
        let mut t = SumTree::new(cap).unwrap();
        t.set_used(cap);
        let mut p = vec![0.0f64; cap];
        for op in seq {
            match op {
                Op::Set(v) => {
                    let v: Vec<(usize, f64)> = v.into_iter().map(|(i, x)| (i % cap, x)).collect();
                    let (idx, val): (Vec<usize>, Vec<f64>) = v.iter().cloned().unzip();
                    t.set_batch(&idx, &val).unwrap();
                    for (i, x) in v { p[i] = x; }
                }
                Op::Rebuild(v) => {
                    t.rebuild(&v[..cap]).unwrap();
                    p.copy_from_slice(&v[..cap]);
                }
            }
            let sum: f64 = p.iter().sum();
            prop_assert!((t.total() - sum).abs() <= 1e-12 * sum.max(1e-300));
            prop_assert_eq!(t.min(), p.iter().cloned().fold(f64::INFINITY, f64::min));
            prop_assert_eq!(t.max(), p.iter().cloned().fold(0.0, f64::max));
        }
        let total = t.total();
        if total > 0.0 {
            for q in &qs {
                let k = t.find(q * total);
                prop_assert!(p[k] > 0.0);
                // the tree and the naive scan agree except where rounding puts u on a boundary
                let n = naive_find(&p, q * total);
                if k != n {
                    let before: f64 = p[..k.min(n)].iter().sum::<f64>() + p[k.min(n)];
                    prop_assert!((before - q * total).abs() <= 1e-9 * total, "tree {} naive {}", k, n);
                }
            }
        }
    }
}

/// DEER's tree and the mechanism control's over the same wrapped buffer and priorities: 80
/// transitions in a ring of 50 (ids 30..80 held, steps = ids), a boundary at step 60, so the
/// post-change part is ids 61..80 and the pre-change part 30..61, across the ring's seam.
fn deer_and_flat() -> (ReplayBuffer, Box<dyn Sampler>, Box<dyn Sampler>, Vec<f64>) {
    let (cap, n) = (50, 80);
    let mut deer_s = new_sampler(&cfg(SamplerKind::Deer, cap)).unwrap();
    let mut flat = new_sampler(&cfg(SamplerKind::DeerFlat, cap)).unwrap();
    let b = filled(cap, n, &mut deer_s);
    let _ = filled(cap, n, &mut flat);
    let mut rng = Rng::new(9, 9);
    let ids: Vec<u64> = (30..80).collect();
    // priorities as DEER sets them, uneven inside each part
    let p: Vec<f64> = ids.iter().map(|_| 0.05 + rng.uniform()).collect();
    for s in [&mut deer_s, &mut flat] {
        let pr = s.priorities().unwrap();
        assert_eq!(pr.set_priorities(&b, &ids, &p).unwrap(), 50);
        pr.set_boundary(Some(60));
    }
    (b, deer_s, flat, p)
}

#[test]
fn deer_flat_gives_each_part_deers_mass_and_is_uniform_inside_it() {
    let (b, mut deer_s, mut flat, p) = deer_and_flat();
    let alpha = 0.6;
    // DEER's mass on the post-change part, by hand in float64 (leaves p^alpha)
    let leaf: Vec<f64> = p.iter().map(|x| x.powf(alpha)).collect();
    let q = leaf[31..].iter().sum::<f64>() / leaf.iter().sum::<f64>();
    let parts = deer_core::replay::sampler::Parts::of(&b, flat.priorities_ref().unwrap().tree(), Some(60));
    assert_eq!((parts.pre.clone(), parts.post.clone()), (30..61, 61..80));
    assert!((parts.q - q).abs() < 1e-12, "{} vs {q}", parts.q);
    let (batch, rounds) = (32, 4000);
    let mut rng = Rng::new(5, 5);
    let (mut per_slot, mut deer_post, mut flat_post) = (vec![0u64; 50], 0u64, 0u64);
    for _ in 0..rounds {
        let s = &flat.sample(&b, batch, 0.5, &mut rng).unwrap()[0].sample;
        let post = s.ids.iter().filter(|&&id| id > 60).count();
        // stratified over the parts: floor or ceil of n q post-change draws in every batch
        let nq = batch as f64 * q;
        assert!(
            post as f64 >= nq.floor() && post as f64 <= nq.ceil(),
            "{post} post draws, n q = {nq}"
        );
        flat_post += post as u64;
        for &slot in &s.slots {
            per_slot[slot] += 1;
        }
        let d = &deer_s.sample(&b, batch, 0.5, &mut rng).unwrap()[0].sample;
        deer_post += d.ids.iter().filter(|&&id| id > 60).count() as u64;
    }
    let total = (batch * rounds) as f64;
    // the control's share of post-change draws against DEER's own draws from its tree
    let (fq, dq) = (flat_post as f64 / total, deer_post as f64 / total);
    assert!(
        (fq - dq).abs() < 0.01 && (fq - q).abs() < 0.002,
        "control {fq}, DEER {dq}, tree {q}"
    );
    // uniform inside each part: chi-square of the per-slot counts (49 dof, 0.999 quantile 85.35)
    let probs: Vec<f64> = (0..50)
        .map(|slot| {
            let id = b.id_at(slot);
            if id > 60 { q / 19.0 } else { (1.0 - q) / 31.0 }
        })
        .collect();
    let x = chi2(&per_slot, &probs);
    assert!(x < 85.35, "chi-square {x} against uniform inside each part");
}

#[test]
fn deer_flat_weights_follow_eq18_from_its_own_probabilities() {
    let (b, _, mut flat, _) = deer_and_flat();
    let q = deer_core::replay::sampler::Parts::of(&b, flat.priorities_ref().unwrap().tree(), Some(60)).q;
    let mut rng = Rng::new(6, 6);
    let beta = 0.4 + 0.6 * 0.25;
    let s = &flat.sample(&b, 40, 0.25, &mut rng).unwrap()[0].sample;
    // P(k) = q / 19 after the boundary, (1 - q) / 31 before; w = (N P)^-beta / max over the batch
    let prob = |id: u64| if id > 60 { q / 19.0 } else { (1.0 - q) / 31.0 };
    let w: Vec<f64> = s.ids.iter().map(|&id| (50.0 * prob(id)).powf(-beta)).collect();
    let wmax = w.iter().cloned().fold(0.0, f64::max);
    for (got, want) in s.weights.iter().zip(&w) {
        assert!(
            ((*got as f64) - want / wmax).abs() < 1e-6,
            "{got} vs {}",
            want / wmax
        );
    }
    // before any change point: uniform over the buffer, every weight 1
    flat.priorities().unwrap().set_boundary(None);
    let s = &flat.sample(&b, 40, 0.25, &mut rng).unwrap()[0].sample;
    assert!(s.weights.iter().all(|&w| w == 1.0), "{:?}", s.weights);
}

/// Choosing a sampler yields DEER's pairing by type: every DEER kind (DEER, its ablations, the
/// mechanism control) builds a sampler whose priorities DEER sets and has a DEER variant; every
/// baseline builds a plain one and has none.
#[test]
fn every_deer_sampler_is_built_with_priorities_to_set_and_every_baseline_without() {
    use deer_core::replay::sampler::{Built, build};
    for k in SamplerKind::ALL {
        if k == SamplerKind::DeerShare {
            // the timing control replays a DEER run's trace: built with it, never from settings alone
            let e = build(&cfg(k, 64))
                .err()
                .expect("deer-share built from settings alone");
            assert!(e.to_string().contains("share"), "{e}");
            assert!(!k.is_deer() && deer_core::adapt::priority::Variant::of(k).is_none() && k.is_weighted());
            continue;
        }
        let built = build(&cfg(k, 64)).unwrap();
        let deer = matches!(built, Built::Deer(_));
        assert_eq!(deer, k.is_deer(), "{}", k.name());
        assert_eq!(
            deer_core::adapt::priority::Variant::of(k).is_some(),
            deer,
            "{}",
            k.name()
        );
        let kind = match &built {
            Built::Plain(s) => s.kind(),
            Built::Deer(s) => s.kind(),
        };
        assert_eq!(kind, k);
    }
}
