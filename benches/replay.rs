//! Criterion: PER sample (indices + IS weights), priority update and whole-tree rebuild at 1M.
use criterion::{Criterion, criterion_group, criterion_main};
use deer::replay::{ReplayBuffer, ReplayConfig, SamplerKind, SumTree};
use deer::rng::Rng;

const CAP: usize = 1_000_000;

fn per(c: &mut Criterion) {
    let cfg = ReplayConfig {
        capacity: CAP,
        sampler: SamplerKind::Per,
        ..ReplayConfig::default()
    };
    let mut s = deer::replay::sampler::new(&cfg).unwrap();
    let mut b = ReplayBuffer::new(CAP, 1, 1).unwrap();
    let n = 10_000;
    let (x, t, p) = (vec![0.0f32; n], vec![false; n], vec![0u32; n]);
    while b.inserted() < CAP as u64 {
        let ids = b.push_batch(&x, &x, &x, &x, &t, &p, 0).unwrap();
        s.on_insert(&b, ids).unwrap();
    }
    let mut rng = Rng::new(0, 0);
    let leaves: Vec<f64> = (0..CAP).map(|_| rng.uniform_range(0.01, 10.0)).collect();
    s.priorities().unwrap().rebuild(&b, &leaves).unwrap();
    c.bench_function("per/sample_256", |bench| {
        bench.iter(|| s.sample(&b, 256, 0.5, &mut rng).unwrap())
    });
    let ids = s.sample(&b, 256, 0.5, &mut rng).unwrap().remove(0).sample.ids;
    let td = vec![0.7f32; 256];
    c.bench_function("per/update_256", |bench| {
        bench.iter(|| s.update(&b, &ids, &td).unwrap())
    });
    let mut tree = SumTree::new(CAP).unwrap();
    c.bench_function("sum_tree/rebuild_1M", |bench| {
        bench.iter(|| tree.rebuild(&leaves).unwrap())
    });
}

criterion_group! { name = benches; config = Criterion::default().sample_size(20); targets = per }
criterion_main!(benches);
