//! Criterion: DEER's whole-buffer priority refresh (|TD|, DoE, p^alpha) for Hopper-sized transitions
//! with the paper's networks, on the CPU path and on the WGSL path (whatever adapter wgpu finds:
//! lavapipe on CI). `deer bench priorities` gives the same figures as JSON at any capacity.
use criterion::{Criterion, criterion_group, criterion_main};
use deer::adapt::refresh::refresh_cpu;
use deer::agent::Algo;
use deer::bench::RefreshFixture;
use deer::env::Task;
use deer::gpu::{GpuContext, GpuRefresh, GpuRefreshOptions};

const ROWS: usize = 4096;

fn priorities(c: &mut Criterion) {
    let fx = RefreshFixture::new(Task::Hopper, Algo::Sac, ROWS).unwrap();
    let t = fx.transitions();
    c.bench_function("priorities/cpu_hopper_4096", |b| {
        b.iter(|| fx.rule.leaves(&refresh_cpu(&t, &fx.nets, 4096), t.step))
    });
    match GpuContext::open(true).unwrap() {
        Some(ctx) => {
            let name = format!("priorities/gpu_hopper_4096 ({})", ctx.adapter.name);
            let mut g = GpuRefresh::new(
                ctx,
                &fx.nets,
                t.obs_dim,
                t.act_dim,
                ROWS,
                GpuRefreshOptions::default(),
            )
            .unwrap();
            g.sync(&t, ROWS as u64).unwrap();
            c.bench_function(&name, |b| b.iter(|| g.run(&fx.nets, &fx.rule, ROWS).unwrap()));
        }
        None => eprintln!("priorities/gpu: skipped, wgpu found no adapter"),
    }
}

criterion_group! { name = benches; config = Criterion::default().sample_size(10); targets = priorities }
criterion_main!(benches);
