//! SAC and TD3 on probe problems with known answers (in the spirit of Stable-Baselines3's probe
//! environments), the soft target update, and determinism. Batches are built directly, so each
//! test isolates one part of the update.

use burn::prelude::*;
use deer::agent::nets::Mlp;
use deer::agent::params::{flat_params, soft_update};
use deer::agent::{ActionScale, Agent, AgentConfig, Algo};
use deer::replay::{Batch, TrainBatch};
use deer::rng::Rng;

fn cfg(algo: Algo) -> AgentConfig {
    AgentConfig {
        algo,
        hidden: vec![32, 32],
        batch_size: 64,
        // a near-zero, fixed temperature: SAC's soft values then equal the plain ones
        alpha: 1e-4,
        autotune: false,
        ..AgentConfig::default()
    }
}

fn agent(obs_dim: usize, act_dim: usize, c: &AgentConfig) -> Agent {
    let scale = ActionScale::from_bounds(&vec![[-1.0, 1.0]; act_dim]);
    Agent::new(c, obs_dim, scale, &Device::flex(), 0).unwrap()
}

/// Train on batches from `make` for `steps` updates.
fn train(a: &mut Agent, steps: usize, n: usize, mut make: impl FnMut(&mut Rng, &mut Agent) -> Batch) {
    let mut rng = Rng::new(1, 1);
    let tb = vec![TrainBatch::whole(n)];
    for _ in 0..steps {
        let b = make(&mut rng, a);
        a.update(&tb, &[b], &mut rng).unwrap();
    }
}

fn batch(obs: Vec<f32>, action: Vec<f32>, reward: Vec<f32>, next_obs: Vec<f32>, done: Vec<f32>) -> Batch {
    Batch {
        obs,
        action,
        reward,
        next_obs,
        done,
    }
}

#[test]
fn constant_reward_terminal_gives_q_one() {
    for algo in [Algo::Sac, Algo::Td3] {
        let c = cfg(algo);
        let mut a = agent(1, 1, &c);
        train(&mut a, 400, 64, |rng, _| {
            let o: Vec<f32> = (0..64).map(|_| rng.uniform_range(-1.0, 1.0) as f32).collect();
            let act: Vec<f32> = (0..64).map(|_| rng.uniform_range(-1.0, 1.0) as f32).collect();
            batch(o.clone(), act, vec![1.0; 64], o, vec![1.0; 64])
        });
        let (q1, q2) = a.q_values(&[0.3, -0.7], &[0.5, -0.2], 2);
        for q in q1.iter().chain(&q2) {
            assert!((q - 1.0).abs() < 0.05, "{algo:?}: Q = {q}, expected 1");
        }
    }
}

#[test]
fn observation_dependent_reward_is_learned() {
    for algo in [Algo::Sac, Algo::Td3] {
        let c = cfg(algo);
        let mut a = agent(1, 1, &c);
        train(&mut a, 600, 64, |rng, _| {
            let o: Vec<f32> = (0..64)
                .map(|_| if rng.uniform() < 0.5 { -1.0 } else { 1.0 })
                .collect();
            let act: Vec<f32> = (0..64).map(|_| rng.uniform_range(-1.0, 1.0) as f32).collect();
            batch(o.clone(), act, o.clone(), o, vec![1.0; 64])
        });
        let (q1, _) = a.q_values(&[-1.0, 1.0], &[0.0, 0.0], 2);
        assert!(
            (q1[0] + 1.0).abs() < 0.1 && (q1[1] - 1.0).abs() < 0.1,
            "{algo:?}: Q = {q1:?}, expected [-1, 1]"
        );
    }
}

#[test]
fn action_dependent_reward_finds_the_best_action() {
    // r = -(a - 0.3)^2, one step: the best action is 0.3
    for algo in [Algo::Sac, Algo::Td3] {
        let c = cfg(algo);
        let mut a = agent(1, 1, &c);
        train(&mut a, 1500, 64, |rng, agent| {
            let o = vec![0.0f32; 64];
            // half the actions from the policy (so the critic is accurate near it), half uniform
            let mut act = agent.act(&o[..32], 32, true, rng);
            act.extend((0..32).map(|_| rng.uniform_range(-1.0, 1.0) as f32));
            let r = act.iter().map(|x| -(x - 0.3) * (x - 0.3)).collect();
            batch(o.clone(), act, r, o, vec![1.0; 64])
        });
        let mut rng = Rng::new(2, 2);
        let best = a.act(&[0.0], 1, false, &mut rng)[0];
        assert!(
            (best - 0.3).abs() < 0.1,
            "{algo:?}: deterministic action {best}, expected 0.3"
        );
    }
}

#[test]
fn one_step_discounting() {
    // s0 -> (r 0) -> s1 -> (r 1, terminal): Q(s1) = 1 and Q(s0) = gamma
    for algo in [Algo::Sac, Algo::Td3] {
        let c = cfg(algo);
        let mut a = agent(1, 1, &c);
        train(&mut a, 1500, 64, |rng, _| {
            let first: Vec<bool> = (0..64).map(|_| rng.uniform() < 0.5).collect();
            let o = first.iter().map(|&f| if f { 0.0 } else { 1.0 }).collect();
            let act = (0..64).map(|_| rng.uniform_range(-1.0, 1.0) as f32).collect();
            let r = first.iter().map(|&f| if f { 0.0 } else { 1.0 }).collect();
            let next = vec![1.0; 64];
            let d = first.iter().map(|&f| if f { 0.0 } else { 1.0 }).collect();
            batch(o, act, r, next, d)
        });
        let (q1, _) = a.q_values(&[0.0, 1.0], &[0.0, 0.0], 2);
        assert!((q1[1] - 1.0).abs() < 0.05, "{algo:?}: Q(s1) = {}", q1[1]);
        assert!(
            (q1[0] - 0.99).abs() < 0.05,
            "{algo:?}: Q(s0) = {}, expected gamma",
            q1[0]
        );
    }
}

#[test]
fn soft_update_is_polyak_averaging() {
    let dev = Device::flex();
    dev.seed(3);
    let online = Mlp::new(3, &[4], 2, &dev);
    let target = Mlp::new(3, &[4], 2, &dev);
    let (p, q) = (flat_params(&online), flat_params(&target));
    assert_ne!(p, q);
    let updated = flat_params(&soft_update(target, &online, 0.25));
    for ((u, p), q) in updated.iter().zip(&p).zip(&q) {
        let want = 0.25 * *p as f64 + 0.75 * *q as f64;
        assert!((*u as f64 - want).abs() < 1e-6, "{u} vs {want}");
    }
    // tau = 1 copies
    let copy = Mlp::new(3, &[4], 2, &dev);
    assert_eq!(flat_params(&soft_update(copy, &online, 1.0)), p);
}

#[test]
fn same_seed_same_first_100_losses() {
    for algo in [Algo::Sac, Algo::Td3] {
        let run = || {
            let c = cfg(algo);
            let mut a = agent(3, 2, &c);
            let mut rng = Rng::new(7, 7);
            let tb = vec![TrainBatch::whole(32)];
            let mut losses = Vec::new();
            for _ in 0..100 {
                let v = |rng: &mut Rng, k| {
                    (0..k)
                        .map(|_| rng.uniform_range(-1.0, 1.0) as f32)
                        .collect::<Vec<_>>()
                };
                let b = batch(
                    v(&mut rng, 96),
                    v(&mut rng, 64),
                    v(&mut rng, 32),
                    v(&mut rng, 96),
                    vec![0.0; 32],
                );
                let s = a.update(&tb, &[b], &mut rng).unwrap();
                losses.push((s.qf_loss(), s.actor_loss));
            }
            (losses, a.flat_params())
        };
        let (l1, p1) = run();
        let (l2, p2) = run();
        assert_eq!(
            l1, l2,
            "{algo:?}: losses differ between two runs with the same seed"
        );
        assert_eq!(p1, p2);
        assert!(l1.iter().all(|(c, _)| c.is_finite()));
    }
}

/// The data-parallel gradient (two half batches on two threads, each on its own fork of the module,
/// gradients added) equals the whole batch's gradient from one backward pass.
#[test]
fn gradients_from_two_halves_equal_the_whole_batch_gradient() {
    use burn::module::Module;
    let device = Device::flex().autodiff();
    let net = Mlp::new(7, &[32, 16], 3, &device);
    let n = 300;
    let mut rng = Rng::new(5, 5);
    let mut v = |k: usize| -> Vec<f32> { (0..k).map(|_| rng.normal() as f32).collect() };
    let (x, t) = (v(n * 7), v(n * 3));
    // the rows' share of mean((net(x) - t)^2)
    let loss = |m: &Mlp, rows: std::ops::Range<usize>| {
        let xs = deer::agent::matrix(&x[rows.start * 7..rows.end * 7], rows.len(), &device);
        let ts = deer::agent::matrix(&t[rows.start * 3..rows.end * 3], rows.len(), &device);
        (m.forward(xs) - ts)
            .powf_scalar(2.0)
            .sum()
            .div_scalar((n * 3) as f64)
    };
    let (value, halves) = deer::agent::grads_in_halves(&net, &device, n, loss);
    let fork = net.clone().fork(&device);
    let whole = loss(&fork, 0..n);
    let want = whole.clone().into_scalar::<f32>();
    assert!((value - want).abs() <= 1e-5 * want.abs(), "{value} vs {want}");
    let whole = burn::optim::GradientsParams::from_grads(whole.backward(), &fork);
    // compare parameter by parameter: apply each gradient set as an SGD step of size 1 and diff
    let step = |g: burn::optim::GradientsParams| {
        let mut opt = burn::optim::SgdConfig::new().init();
        flat_params(&opt.step(1.0, net.clone(), g))
    };
    let (a, b) = (step(halves), step(whole));
    let base = flat_params(&net);
    let mut worst = 0f32;
    for ((x, y), p) in a.iter().zip(&b).zip(&base) {
        let (gx, gy) = (p - x, p - y);
        worst = worst.max((gx - gy).abs() / gy.abs().max(1e-3));
    }
    assert!(worst < 1e-4, "largest relative gradient difference {worst}");
    assert!(a != base, "the gradient step changed nothing");
}

/// The fused Adam is burn's Adam bit for bit: 30 steps of real gradients on an MLP (moments grown
/// from zero, bias corrections changing each step), on the CPU backend where the fused pass runs;
/// and its record loads into burn's Adam (and back), so checkpoints are the same either way.
#[test]
fn fused_adam_is_burns_adam_bit_for_bit() {
    use burn::optim::{AdamConfig, GradientsParams};
    use deer::agent::adam::FusedAdam;
    let device = Device::flex().autodiff();
    device.seed(11);
    // a 64 x 257 layer: long enough for the update in two halves on two threads
    let net = Mlp::new(5, &[64, 257], 2, &device);
    let mut rng = Rng::new(3, 3);
    let mut v = |k: usize| -> Vec<f32> { (0..k).map(|_| rng.normal() as f32).collect() };
    let data: Vec<(Vec<f32>, Vec<f32>)> = (0..30).map(|_| (v(40 * 5), v(40 * 2))).collect();
    let grads = |m: &Mlp, (x, t): &(Vec<f32>, Vec<f32>)| {
        let xs = deer::agent::matrix(x, 40, &device);
        let ts = deer::agent::matrix(t, 40, &device);
        let loss = (m.forward(xs) - ts).powf_scalar(2.0).mean();
        GradientsParams::from_grads(loss.backward(), m)
    };
    let train = |mut opt: burn::optim::ModuleOptimizer, steps: std::ops::Range<usize>, mut m: Mlp| {
        for d in &data[steps] {
            let g = grads(&m, d);
            m = opt.step(1e-3, m, g);
        }
        (m, opt)
    };
    let burn_adam = || AdamConfig::new().with_epsilon(1e-8).init();
    let (want, _) = train(burn_adam(), 0..30, net.clone());
    let (got, _) = train(FusedAdam::module_optimizer(), 0..30, net.clone());
    let (want, got) = (flat_params(&want), flat_params(&got));
    assert_ne!(want, flat_params(&net), "Adam changed nothing");
    let differ = want
        .iter()
        .zip(&got)
        .filter(|(a, b)| a.to_bits() != b.to_bits())
        .count();
    assert_eq!(
        differ,
        0,
        "{differ} of {} parameters differ from burn's Adam",
        want.len()
    );
    // 10 fused steps, the record into burn's Adam for 10 more, back into the fused one for 10
    let (m, fused) = train(FusedAdam::module_optimizer(), 0..10, net.clone());
    let (m, plain) = train(burn_adam().load_record(fused.to_record()), 10..20, m);
    let (m, _) = train(
        FusedAdam::module_optimizer().load_record(plain.to_record()),
        20..30,
        m,
    );
    assert_eq!(
        flat_params(&m),
        want,
        "optimizer records differ between the fused and burn's Adam"
    );
}

/// Building an agent makes every rayon worker (where updates run) flush subnormals, as XLA does:
/// a subnormal product is zero there, and stays subnormal on a thread outside the pool.
#[test]
#[cfg(target_arch = "x86_64")]
fn updates_run_on_threads_that_flush_subnormals() {
    let c = cfg(Algo::Sac);
    let _a = agent(3, 2, &c);
    let tiny = std::hint::black_box(1e-20f32);
    let on_workers = rayon::broadcast(|_| {
        (
            deer::agent::denormals::flushing_here(),
            std::hint::black_box(tiny) * std::hint::black_box(tiny),
        )
    });
    assert!(on_workers.iter().all(|&(f, p)| f && p == 0.0), "{on_workers:?}");
    let outside = std::thread::spawn(move || std::hint::black_box(tiny) * std::hint::black_box(tiny));
    assert!(
        outside.join().unwrap() > 0.0,
        "a thread outside the pool keeps IEEE subnormals"
    );
}

/// The exported policy acts as the agent does (deterministic action, exactly), and a numpy-only
/// reader of the file (safetensors + its metadata, float64 arithmetic) agrees within 1e-5.
#[test]
fn exported_policies_match_the_agent_and_a_numpy_reader() {
    use deer::agent::policy::Policy;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::temp_dir().join(format!("deer-policy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for algo in [Algo::Sac, Algo::Td3] {
        let task = deer::env::Task::Hopper;
        let spec = task.spec();
        let c = AgentConfig {
            algo,
            hidden: vec![32, 24],
            batch_size: 32,
            ..AgentConfig::default()
        };
        let env = deer::env::Env::new(task).unwrap();
        let mut a = Agent::new(
            &c,
            spec.obs_dim,
            ActionScale::from_bounds(&env.action_bounds()),
            &Device::flex(),
            3,
        )
        .unwrap();
        // train a little so the weights are not the initial ones
        train(&mut a, 30, 32, |rng, _| {
            let v = |rng: &mut Rng, k| {
                (0..k)
                    .map(|_| rng.uniform_range(-1.0, 1.0) as f32)
                    .collect::<Vec<_>>()
            };
            batch(
                v(rng, 32 * 11),
                v(rng, 32 * 3),
                v(rng, 32),
                v(rng, 32 * 11),
                vec![0.0; 32],
            )
        });
        let path = dir.join(format!("{algo:?}.safetensors"));
        a.export_policy(task, &path).unwrap();
        let p = Policy::load(&path).unwrap();
        assert_eq!(p.meta.obs_dim, 11);
        assert_eq!(p.meta.hidden, vec![32, 24]);
        let mut rng = Rng::new(8, 8);
        let n = 17;
        let obs: Vec<f32> = (0..n * 11).map(|_| rng.normal() as f32).collect();
        let want = a.act(&obs, n, false, &mut rng);
        let got = p.act(&obs, n).unwrap();
        assert_eq!(
            got, want,
            "{algo:?}: the policy file acts differently from the agent"
        );
        // the numpy reader
        let obs_csv = dir.join("obs.csv");
        let text: String = obs
            .chunks(11)
            .map(|r| r.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(",") + "\n")
            .collect();
        std::fs::write(&obs_csv, text).unwrap();
        let o = std::process::Command::new(root.join(".deps/venv/bin/python"))
            .arg(root.join("tests/reference/policy_numpy.py"))
            .arg(&path)
            .arg(&obs_csv)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let np: Vec<f64> = String::from_utf8_lossy(&o.stdout)
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|s| !s.is_empty())
            .map(|s| s.parse().unwrap())
            .collect();
        assert_eq!(np.len(), got.len());
        let worst = np
            .iter()
            .zip(&got)
            .map(|(x, y)| (x - *y as f64).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-5, "{algo:?}: numpy and deer differ by {worst}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// `while_awake` (the other workers poll for an update's forks) gives `f`'s result and always
/// ends: with forks inside, from many threads at once (as the test harness runs agents), in a pool
/// of one thread, when `f` panics, and a helper gives up once no work comes.
#[test]
fn keeping_workers_awake_always_ends() {
    use deer::agent::workers::{IDLE_LIMIT, poll_until_done, while_awake};
    use std::sync::atomic::AtomicBool;
    use std::sync::mpsc;
    use std::time::Duration;
    fn fib(n: u64) -> u64 {
        if n < 2 {
            n
        } else {
            let (a, b) = rayon::join(|| fib(n - 1), || fib(n - 2));
            a + b
        }
    }
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        // eight threads at once (all spawned before any is joined)
        let threads: Vec<_> = (0..8)
            .map(|_| std::thread::spawn(|| (0..40).map(|_| while_awake(|| fib(16))).sum::<u64>()))
            .collect();
        let many: Vec<u64> = threads.into_iter().map(|h| h.join().unwrap()).collect();
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let single = one.install(|| while_awake(|| fib(12)));
        let panicked = std::panic::catch_unwind(|| while_awake(|| -> u64 { panic!("inside") })).is_err();
        // busy stays set: the helper must still return, on a worker that is not the owner; in a
        // pool of its own, since in the global one the other tests' jobs keep feeding it
        let busy = AtomicBool::new(true);
        let quiet = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let t0 = std::time::Instant::now();
        quiet.install(|| rayon::scope(|_| poll_until_done(&busy, None, IDLE_LIMIT)));
        tx.send((many, single, panicked, t0.elapsed())).unwrap();
    });
    let (many, single, panicked, gave_up) = rx.recv_timeout(Duration::from_secs(60)).expect("hung");
    assert!(many.iter().all(|&s| s == 40 * 987), "{many:?}");
    assert_eq!(single, 144);
    assert!(panicked, "the panic reaches the caller");
    // it gives up (the 60 s receive above is the bound), and not before the idle limit
    assert!(gave_up >= IDLE_LIMIT, "{gave_up:?}");
}

/// A tensor's `f32` values as bit patterns (so NaNs and signed zeros compare exactly).
fn bits(t: Tensor<2>) -> Vec<u32> {
    let v = t.into_data().try_to_vec::<f32>().unwrap();
    v.iter().map(|v| v.to_bits()).collect()
}

/// Each named tensor of the composed ops and of the fused node equal bit for bit.
fn same_bits(names: &[&str], composed: &[Vec<u32>], fused: &[Vec<u32>]) {
    for (name, (c, f)) in names.iter().zip(composed.iter().zip(fused)) {
        let differ = c.iter().zip(f).filter(|(a, b)| a != b).count();
        assert_eq!(differ, 0, "{name}: {differ} of {} values differ", c.len());
    }
}

/// The fused `relu(x W + b)` node (`agent::fused`) gives the composed layer's numbers bit for bit:
/// the output (negative pre-activations zeroed, a NaN row kept NaN), and the gradients of the input,
/// the weights and the bias through a loss that weights each output differently. The fused path is
/// the one that ran: its counter moves by one for the fused call and not for the composed one.
#[test]
fn fused_linear_relu_is_the_composed_layer_bit_for_bit() {
    use burn::nn::LinearConfig;
    use burn::tensor::activation::relu;
    use deer::agent::fused::{Fused, calls_here, linear_relu};
    let device = Device::flex().autodiff();
    device.seed(4);
    let layer = LinearConfig::new(17, 33).init(&device);
    let mut rng = Rng::new(8, 8);
    let mut v = |k: usize| -> Vec<f32> { (0..k).map(|_| rng.normal() as f32).collect() };
    let (mut x, g) = (v(65 * 17), v(65 * 33));
    x[3 * 17 + 5] = f32::NAN;
    let run = |fused: bool| {
        let xs = deer::agent::matrix(&x, 65, &device).require_grad();
        let before = calls_here(Fused::LinearRelu);
        let y = if fused {
            linear_relu(&layer, xs.clone())
        } else {
            relu(layer.forward(xs.clone()))
        };
        assert_eq!(
            calls_here(Fused::LinearRelu) - before,
            fused as u64,
            "fused = {fused}"
        );
        let loss = (y.clone() * deer::agent::matrix(&g, 65, &device)).sum();
        let grads = loss.backward();
        let grad_b = layer
            .bias
            .as_ref()
            .unwrap()
            .grad(&grads)
            .unwrap()
            .unsqueeze::<2>();
        let grad_w = layer.weight.grad(&grads).unwrap();
        let grad_x = xs.grad(&grads).unwrap();
        [y.inner(), grad_x, grad_w, grad_b].map(bits)
    };
    let (composed, fused) = (run(false), run(true));
    same_bits(
        &["output", "input grad", "weight grad", "bias grad"],
        &composed,
        &fused,
    );
    let out: Vec<f32> = fused[0].iter().map(|b| f32::from_bits(*b)).collect();
    assert!(out[3 * 33..4 * 33].iter().all(|v| v.is_nan()), "the NaN row");
    let zeros = out.iter().filter(|v| **v == 0.0).count();
    assert!(zeros > out.len() / 4, "ReLU zeroed only {zeros} of {}", out.len());
}

/// SAC's and TD3's updates on the CPU run their hidden layers through the fused node, and SAC its
/// sample through the fused squashed Gaussian.
#[test]
fn sac_and_td3_updates_run_the_fused_layers() {
    use deer::agent::fused::{Fused, calls};
    for algo in [Algo::Sac, Algo::Td3] {
        let mut a = agent(3, 2, &cfg(algo));
        let (before, sampled) = (calls(Fused::LinearRelu), calls(Fused::SquashedGaussian));
        train(&mut a, 2, 64, |rng, _| {
            let mut v = |k: usize| -> Vec<f32> { (0..k).map(|_| rng.normal() as f32).collect() };
            batch(v(64 * 3), v(64 * 2), v(64), v(64 * 3), vec![0.0; 64])
        });
        assert!(calls(Fused::LinearRelu) > before, "{algo:?}: no fused layer ran");
        if algo == Algo::Sac {
            assert!(
                calls(Fused::SquashedGaussian) > sampled,
                "SAC's fused sample did not run"
            );
        }
    }
}

/// The fused squashed-Gaussian node (`agent::fused::squashed_gaussian`) gives the composed sample's
/// numbers bit for bit: the action, `log pi`, and the gradients of the mean and the log-std through a
/// loss of SAC's actor loss's shape, `log pi` terms minus action terms (`alpha log pi - Q(s, a)`), that
/// weights every action and every `log pi` differently, at bounds whose scale differs per dimension and
/// with some samples deep in tanh's tail.
#[test]
fn fused_squashed_gaussian_is_the_composed_sample_bit_for_bit() {
    use deer::agent::fused::{Fused, calls_here, squashed_gaussian, squashed_gaussian_composed};
    let device = Device::flex().autodiff();
    let (rows, act) = (70, 3);
    let mut rng = Rng::new(6, 6);
    let mut v = |k: usize, s: f32| -> Vec<f32> { (0..k).map(|_| s * rng.normal() as f32).collect() };
    let (mean, log_std, noise) = (v(rows * act, 2.0), v(rows * act, 1.0), v(rows * act, 1.0));
    let (g_action, g_log_prob) = (v(rows * act, 1.0), v(rows, 1.0));
    let scale = ActionScale::from_bounds(&[[-1.0, 1.0], [-0.4, 0.4], [-3.0, 1.0]]);
    let (s, b) = scale.tensors(&device);
    let run = |fused: bool| {
        let m = deer::agent::matrix(&mean, rows, &device).require_grad();
        let l = deer::agent::matrix(&log_std, rows, &device).require_grad();
        let z = deer::agent::matrix(&noise, rows, &device);
        let before = calls_here(Fused::SquashedGaussian);
        let (a, lp) = if fused {
            squashed_gaussian(m.clone(), l.clone(), z, &s, &b)
        } else {
            squashed_gaussian_composed(m.clone(), l.clone(), z, &s, &b)
        };
        assert_eq!(calls_here(Fused::SquashedGaussian) - before, fused as u64);
        let loss = (lp.clone() * deer::agent::matrix(&g_log_prob, rows, &device)).sum()
            - (a.clone() * deer::agent::matrix(&g_action, rows, &device)).sum();
        let grads = loss.backward();
        let (gm, gl) = (m.grad(&grads).unwrap(), l.grad(&grads).unwrap());
        [a.inner(), lp.inner(), gm, gl].map(bits)
    };
    let (composed, fused) = (run(false), run(true));
    same_bits(
        &["action", "log pi", "mean grad", "log-std grad"],
        &composed,
        &fused,
    );
}
