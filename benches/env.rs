//! Criterion: one env step per task, and a 16-copy vector step on 1 and 2 threads.
use criterion::{Criterion, criterion_group, criterion_main};
use deer::bench::random_actions;
use deer::env::{Env, PhysicsSchedule, StepBatch, Task, VecEnv};
use deer::rng::Rng;

fn env_step(c: &mut Criterion) {
    for task in Task::ALL {
        let mut env = Env::new(task).unwrap();
        let mut rng = Rng::new(0, 0);
        let acts = random_actions(&env, 1, 64, &mut rng);
        let mut i = 0;
        c.bench_function(&format!("env_step/{task}"), |b| {
            b.iter(|| {
                let a: Vec<f64> = acts[i % 64].iter().map(|&x| x as f64).collect();
                i += 1;
                let o = env.step(&a).unwrap();
                if o.terminated || o.truncated {
                    env.reset(&mut rng);
                }
            })
        });
    }
}

fn vec_step(c: &mut Criterion) {
    for threads in [1, 2] {
        let mut v = VecEnv::new(Task::Hopper, 16, 0, threads, PhysicsSchedule::default()).unwrap();
        let mut rng = Rng::new(0, 0);
        let acts = random_actions(&Env::new(Task::Hopper).unwrap(), 16, 64, &mut rng);
        let mut batch = StepBatch::default();
        let mut i = 0;
        c.bench_function(&format!("vec_step/hopper-v4/16envs/{threads}threads"), |b| {
            b.iter(|| {
                v.step(&acts[i % 64], &mut batch).unwrap();
                i += 1;
            })
        });
    }
}

criterion_group!(benches, env_step, vec_step);
criterion_main!(benches);
