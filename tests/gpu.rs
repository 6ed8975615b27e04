//! The WGSL priority refresh against the CPU refresh (burn flex, f32) and the float64 reference, with
//! random weights and data at every task's dimensions, at row counts that are not multiples of the
//! workgroup tile, over several chunks, across ring-buffer wrap-around (incremental upload), and for
//! every DEER variant. On CI this runs on lavapipe (Debian's mesa-vulkan-drivers); a test skips,
//! saying so, only when wgpu finds no adapter at all.
//!
//! Error measure: |gpu - ref| / max(|ref|, 1), i.e. relative for values of magnitude >= 1 and
//! absolute below (|TD| and DoE are differences of O(1) critic values and can be ~0); bound 1e-4.

use deer::adapt::Variant;
use deer::adapt::refresh::{
    ActorWeights, Dense, MlpWeights, PriorityParams, RefreshNets, RefreshOutput, TargetPolicy, Transitions,
    TwinWeights, refresh_cpu, refresh_f64,
};
use deer::env::task::Task;
use deer::gpu::{GpuContext, GpuRefresh, GpuRefreshOptions, PriorityBackend};
use deer::replay::ReplayBuffer;
use deer::rng::{Rng, TargetNoise};

mod common;
use common::run as deer_cli;

const BOUND: f64 = 1e-4;

/// Plain |TD| priorities (no change point yet).
const TD_ONLY: PriorityParams = PriorityParams {
    variant: Variant::Full,
    boundary: None,
    s_weight: 0.0,
    eps: 1e-6,
    alpha: 0.6,
    scale: 1.0,
};

fn context() -> Option<GpuContext> {
    match GpuContext::open(true).expect("opening a wgpu device") {
        Some(c) => {
            eprintln!("gpu tests on {}", c.adapter);
            Some(c)
        }
        None => {
            // .ci/run sets this: there lavapipe is installed, so a missing adapter is a failure
            if std::env::var_os("DEER_REQUIRE_ADAPTER").is_some() {
                panic!("DEER_REQUIRE_ADAPTER is set but wgpu found no adapter");
            }
            eprintln!("SKIPPED: wgpu found no adapter at all (install mesa-vulkan-drivers for lavapipe)");
            None
        }
    }
}

fn dense(rng: &mut Rng, fan_in: usize, fan_out: usize) -> Dense {
    let k = 1.0 / (fan_in as f64).sqrt();
    Dense {
        w: (0..fan_in * fan_out)
            .map(|_| rng.uniform_range(-k, k) as f32)
            .collect(),
        b: (0..fan_out).map(|_| rng.uniform_range(-k, k) as f32).collect(),
        fan_in,
        fan_out,
    }
}

fn mlp(rng: &mut Rng, sizes: &[usize]) -> MlpWeights {
    MlpWeights {
        layers: sizes.windows(2).map(|w| dense(rng, w[0], w[1])).collect(),
    }
}

fn twin(rng: &mut Rng, od: usize, ad: usize, hidden: &[usize]) -> TwinWeights {
    let sizes: Vec<usize> = [od + ad].iter().chain(hidden).chain(&[1]).copied().collect();
    TwinWeights {
        q1: mlp(rng, &sizes),
        q2: mlp(rng, &sizes),
    }
}

/// Random networks shaped as SAC's (trunk with ReLU, then mean and log-std heads, a temperature) or
/// TD3's (one MLP, target smoothing noise), with a step's target noise.
fn nets(seed: u64, od: usize, ad: usize, hidden: &[usize], sac: bool, snapshot: bool) -> RefreshNets {
    let mut rng = Rng::new(seed, 11);
    let last = *hidden.last().unwrap();
    let actor = if sac {
        let trunk: Vec<usize> = [od].iter().chain(hidden).copied().collect();
        ActorWeights {
            trunk: mlp(&mut rng, &trunk),
            policy: TargetPolicy::Sac {
                mean: dense(&mut rng, last, ad),
                log_std: dense(&mut rng, last, ad),
                alpha: 0.17,
            },
            scale: (0..ad).map(|_| rng.uniform_range(0.2, 2.0) as f32).collect(),
            bias: (0..ad).map(|_| rng.uniform_range(-0.5, 0.5) as f32).collect(),
        }
    } else {
        let sizes: Vec<usize> = [od].iter().chain(hidden).chain(&[ad]).copied().collect();
        ActorWeights {
            trunk: mlp(&mut rng, &sizes),
            policy: TargetPolicy::Td3 {
                policy_noise: 0.4,
                noise_clip: 0.5,
            },
            scale: (0..ad).map(|_| rng.uniform_range(0.5, 1.5) as f32).collect(),
            bias: (0..ad).map(|_| rng.uniform_range(-0.2, 0.2) as f32).collect(),
        }
    };
    RefreshNets {
        critic: twin(&mut rng, od, ad, hidden),
        target: twin(&mut rng, od, ad, hidden),
        snapshot: snapshot.then(|| twin(&mut rng, od, ad, hidden)),
        actor,
        gamma: 0.99,
        noise: TargetNoise::new(seed, 1_234_567, 0),
    }
}

/// Transition arrays with random contents; steps start at `step0`.
struct Data {
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<u8>,
    step: Vec<u64>,
    od: usize,
    ad: usize,
}

impl Data {
    fn new(seed: u64, rows: usize, od: usize, ad: usize, step0: u64) -> Data {
        let mut rng = Rng::new(seed, 12);
        let mut f = |k: usize, s: f64| -> Vec<f32> { (0..k).map(|_| (s * rng.normal()) as f32).collect() };
        let (obs, action, reward, next_obs) = (
            f(rows * od, 1.0),
            f(rows * ad, 0.6),
            f(rows, 1.0),
            f(rows * od, 1.0),
        );
        Data {
            obs,
            action,
            reward,
            next_obs,
            terminated: (0..rows).map(|k| u8::from(k % 7 == 3)).collect(),
            step: (0..rows as u64).map(|k| step0 + k).collect(),
            od,
            ad,
        }
    }

    fn view(&self, rows: usize) -> Transitions<'_> {
        let (od, ad) = (self.od, self.ad);
        Transitions {
            // ids past 2^32, so both halves reach the shader's noise
            ids: (0..rows as u64).map(|k| (5u64 << 32) + 3 * k).collect(),
            obs: &self.obs[..rows * od],
            action: &self.action[..rows * ad],
            reward: &self.reward[..rows],
            next_obs: &self.next_obs[..rows * od],
            terminated: &self.terminated[..rows],
            step: &self.step[..rows],
            obs_dim: od,
            act_dim: ad,
        }
    }
}

fn max_err(got: &[f32], want: impl IntoIterator<Item = f64>) -> f64 {
    let want: Vec<f64> = want.into_iter().collect();
    assert_eq!(got.len(), want.len(), "lengths differ");
    got.iter()
        .zip(&want)
        .map(|(&g, &w)| {
            assert!(g.is_finite(), "non-finite GPU value {g} (want {w})");
            (g as f64 - w).abs() / w.abs().max(1.0)
        })
        .fold(0.0, f64::max)
}

/// Sweep on the GPU and compare |TD|, DoE and leaves with the CPU path and the f64 reference.
fn check(
    ctx: GpuContext,
    label: &str,
    nets: &RefreshNets,
    data: &Data,
    rows: usize,
    rule: &PriorityParams,
    opts: GpuRefreshOptions,
) -> GpuRefresh {
    let t = data.view(rows);
    let mut g = GpuRefresh::new(ctx, nets, data.od, data.ad, rows, opts).unwrap();
    g.sync(&t, rows as u64).unwrap();
    let (out, leaves) = g.run(nets, rule, rows).unwrap();
    compare(label, &g, nets, &t, rule, &out, &leaves);
    g
}

fn compare(
    label: &str,
    g: &GpuRefresh,
    nets: &RefreshNets,
    t: &Transitions,
    rule: &PriorityParams,
    out: &RefreshOutput,
    leaves: &[f32],
) {
    let (td64, doe64) = refresh_f64(t, nets);
    let leaf64: Vec<f64> = (0..t.len())
        .map(|k| rule.leaf(t.step[k], doe64[k], td64[k]))
        .collect();
    let cpu = refresh_cpu(t, nets, 512);
    let leaf_cpu = rule.leaves(&cpu, t.step);
    let errs = [
        max_err(&out.abs_td, td64.iter().copied()),
        max_err(&out.doe, doe64.iter().copied()),
        max_err(leaves, leaf64.iter().copied()),
        max_err(&out.abs_td, cpu.abs_td.iter().map(|&v| v as f64)),
        max_err(&out.doe, cpu.doe.iter().map(|&v| v as f64)),
        max_err(leaves, leaf_cpu.iter().copied()),
    ];
    eprintln!(
        "{label}: {} rows, {} chunks, tile {}: vs f64 td {:.1e} doe {:.1e} leaf {:.1e}; vs cpu td {:.1e} doe {:.1e} leaf {:.1e}",
        t.len(),
        g.chunks(),
        g.tile(),
        errs[0],
        errs[1],
        errs[2],
        errs[3],
        errs[4],
        errs[5]
    );
    for (e, what) in errs
        .iter()
        .zip(["td/f64", "doe/f64", "leaf/f64", "td/cpu", "doe/cpu", "leaf/cpu"])
    {
        assert!(*e <= BOUND, "{label}: {what} max error {e:.2e} > {BOUND:.0e}");
    }
    // the test data must exercise what it claims: non-trivial values in both regimes
    assert!(out.abs_td.iter().any(|&v| v > 0.1), "{label}: |TD| all tiny");
    if nets.snapshot.is_some() {
        assert!(out.doe.iter().any(|&v| v > 0.05), "{label}: DoE all tiny");
    } else {
        assert!(
            out.doe.iter().all(|&v| v == 0.0),
            "{label}: DoE without a snapshot"
        );
    }
}

#[test]
fn every_task_sac_with_snapshot_matches_cpu_and_f64() {
    let Some(mut ctx) = context() else { return };
    for (i, task) in Task::ALL.iter().enumerate() {
        let s = task.spec();
        let (od, ad) = (s.obs_dim, s.act_dim);
        let rows = 1037 + 13 * i; // not a multiple of any tile
        let n = nets(i as u64, od, ad, &[256, 256], true, true);
        let data = Data::new(i as u64, rows, od, ad, 10_000);
        let rule = PriorityParams {
            variant: Variant::Full,
            boundary: Some(10_000 + rows as u64 / 2), // both regimes
            s_weight: 0.37,
            eps: 1e-6,
            alpha: 0.6,
            scale: 1.0,
        };
        let g = check(
            ctx,
            task.name(),
            &n,
            &data,
            rows,
            &rule,
            GpuRefreshOptions::default(),
        );
        ctx = g.into_context();
    }
}

#[test]
fn the_scale_free_reading_divides_doe_and_td_in_the_shader_as_on_the_cpu() {
    // replay.deer.scale = "median-td": Eqs. 15-16 on DoE / s and |TD| / s; the leaves must follow s
    // (a shader that ignored the scale would match the s = 1 leaves, not these)
    let Some(ctx) = context() else { return };
    let s = Task::Hopper.spec();
    let n = nets(11, s.obs_dim, s.act_dim, &[64, 64], true, true);
    let rows = 901;
    let data = Data::new(11, rows, s.obs_dim, s.act_dim, 10_000);
    let rule = PriorityParams {
        variant: Variant::Full,
        boundary: Some(10_000 + rows as u64 / 2),
        s_weight: 0.37,
        eps: 1e-6,
        alpha: 0.6,
        scale: 0.25,
    };
    let g = check(
        ctx,
        "scale 0.25",
        &n,
        &data,
        rows,
        &rule,
        GpuRefreshOptions::default(),
    );
    let mut g = g;
    let (_, scaled) = g.run(&n, &rule, rows).unwrap();
    let (_, raw) = g.run(&n, &PriorityParams { scale: 1.0, ..rule }, rows).unwrap();
    let moved = scaled
        .iter()
        .zip(&raw)
        .filter(|(a, b)| (**a - **b).abs() > 1e-3)
        .count();
    assert!(
        moved > rows / 2,
        "only {moved} of {rows} leaves moved with the scale"
    );
}

#[test]
fn td3_without_snapshot_is_plain_td_error() {
    let Some(ctx) = context() else { return };
    let s = Task::Hopper.spec();
    let n = nets(7, s.obs_dim, s.act_dim, &[256, 256], false, false);
    let data = Data::new(7, 777, s.obs_dim, s.act_dim, 0);
    let rule = PriorityParams {
        variant: Variant::Full,
        boundary: None,
        s_weight: 0.0,
        eps: 1e-6,
        alpha: 0.7,
        scale: 1.0,
    };
    let _ = check(
        ctx,
        "hopper td3",
        &n,
        &data,
        777,
        &rule,
        GpuRefreshOptions::default(),
    );
}

#[test]
fn variants_odd_widths_small_tiles_and_many_chunks() {
    let Some(mut ctx) = context() else { return };
    // widths that are not multiples of 4, deeper nets, boundary steps beyond 2^32 (split in halves)
    let (od, ad) = (11, 3);
    let step0 = (1u64 << 32) - 200;
    let data = Data::new(3, 1001, od, ad, step0);
    for (k, (variant, tile)) in [
        (Variant::Full, 4),
        (Variant::NoDw, 8),
        (Variant::TdOnly, 16),
        (Variant::DoeOnly, 64),
    ]
    .into_iter()
    .enumerate()
    {
        let n = nets(20 + k as u64, od, ad, &[30, 17, 45], k % 2 == 0, true);
        let rule = PriorityParams {
            variant,
            boundary: Some(step0 + 500),
            s_weight: 0.8,
            eps: 1e-6,
            alpha: 0.6,
            scale: 1.0,
        };
        let opts = GpuRefreshOptions {
            max_chunk_rows: Some(97 + 50 * k),
            tile: Some(tile),
        };
        let g = check(
            ctx,
            &format!("{variant:?} tile {tile}"),
            &n,
            &data,
            1001,
            &rule,
            opts,
        );
        assert!(g.chunks() > 1, "expected several chunks");
        ctx = g.into_context();
    }
}

#[test]
fn incremental_upload_follows_the_ring() {
    let Some(ctx) = context() else { return };
    let (od, ad, cap) = (8, 2, 500);
    let n = nets(5, od, ad, &[64, 64], true, true);
    let rule = PriorityParams {
        variant: Variant::Full,
        boundary: Some(400),
        s_weight: 0.5,
        eps: 1e-6,
        alpha: 0.6,
        scale: 1.0,
    };
    let opts = GpuRefreshOptions {
        max_chunk_rows: Some(128),
        tile: None,
    };
    let mut g = GpuRefresh::new(ctx, &n, od, ad, cap, opts).unwrap();
    // the replay ring itself (capacity 500), fed one transition per env step from a stream of 1400
    let stream = Data::new(9, 1400, od, ad, 0);
    let mut ring = ReplayBuffer::new(cap, od, ad).unwrap();
    let insert = |ring: &mut ReplayBuffer, count: usize| {
        for _ in 0..count {
            let k = ring.inserted() as usize;
            ring.push_batch(
                &stream.obs[k * od..(k + 1) * od],
                &stream.action[k * ad..(k + 1) * ad],
                &stream.reward[k..k + 1],
                &stream.next_obs[k * od..(k + 1) * od],
                &[stream.terminated[k] == 1],
                &[0],
                stream.step[k],
            )
            .unwrap();
        }
    };
    // (insert, rows the sync must upload)
    for (count, want_upload) in [(300, 300), (0, 0), (350, 350), (120, 120), (600, 500)] {
        insert(&mut ring, count);
        let t = ring.transitions();
        g.sync(&t, ring.inserted()).unwrap();
        assert_eq!(
            g.last_upload_rows,
            want_upload,
            "after {} insertions",
            ring.inserted()
        );
        let (out, leaves) = g.run(&n, &rule, ring.len()).unwrap();
        compare(
            &format!("ring at {}", ring.inserted()),
            &g,
            &n,
            &t,
            &rule,
            &out,
            &leaves,
        );
    }
}

#[test]
fn bad_input_is_an_error() {
    let Some(ctx) = context() else { return };
    let (od, ad) = (5, 2);
    let n = nets(1, od, ad, &[16], true, false);
    // networks for another task's widths
    let err = GpuRefresh::new(ctx, &n, od + 1, ad, 100, GpuRefreshOptions::default())
        .err()
        .expect("mismatched widths accepted");
    assert!(err.to_string().contains("do not chain"), "{err}");
    let ctx = context().unwrap();
    let mut g = GpuRefresh::new(ctx, &n, od, ad, 100, GpuRefreshOptions::default()).unwrap();
    let data = Data::new(1, 100, od, ad, 0);
    // refreshing before anything is uploaded, or more rows than uploaded
    assert!(g.run(&n, &TD_ONLY, 10).is_err());
    g.sync(&data.view(40), 40).unwrap();
    let err = g.run(&n, &TD_ONLY, 41).unwrap_err();
    assert!(
        err.to_string().contains("41 rows asked for, 40 uploaded"),
        "{err}"
    );
    // a held count that does not match the insertions
    assert!(g.sync(&data.view(40), 41).is_err());
}

#[test]
fn backend_choice() {
    // cpu never opens a device; auto opens one only on a real GPU (lavapipe is software)
    let (ctx, why) = GpuContext::for_backend(PriorityBackend::Cpu).unwrap();
    assert!(ctx.is_none() && why.contains("cpu"), "{why}");
    let (ctx, why) = GpuContext::for_backend(PriorityBackend::Auto).unwrap();
    let real = deer::agent::device::list_adapters().iter().any(|a| !a.software);
    assert_eq!(ctx.is_some(), real, "{why}");
    match GpuContext::for_backend(PriorityBackend::Gpu) {
        Ok((ctx, why)) => assert!(ctx.is_some() && why.contains("gpu"), "{why}"),
        Err(e) => {
            assert!(deer::agent::device::list_adapters().is_empty());
            assert!(e.to_string().contains("adapters found"), "{e}");
        }
    }
}

fn priority_log(dir: &std::path::Path, step: u64) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(dir.join(format!("priorities/step_{step}.csv"))).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        <deer::adapt::PriorityRow as deer::csvio::Row>::header()
    );
    lines
        .map(|l| {
            l.split(',')
                .map(|v| {
                    if v.is_empty() {
                        f64::NAN
                    } else {
                        v.parse().unwrap()
                    }
                })
                .collect()
        })
        .collect()
}

#[test]
fn training_with_gpu_sweeps_matches_the_cpu_path() {
    if context().is_none() {
        return;
    }
    let out = std::env::temp_dir().join(format!("deer-gpu-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    // the ring (capacity 1000) wraps before the end, so later refreshes upload only new rows
    let run = |backend: &str| {
        let text = format!(
            "seed = 3\ntotal_steps = 1300\n[env]\ntask = \"hopper-v4\"\nnum_envs = 2\n\
             [agent]\nalgo = \"sac\"\nhidden = [64, 64]\nbatch_size = 32\n\
             [replay]\ncapacity = 1000\nsampler = \"deer\"\n\
             [replay.deer]\npriority_refresh_every = 200\npriority_log_steps = [202, 1300]\n\
             [train]\nlearning_starts = 200\ndevice = \"cpu\"\npriority_backend = \"{backend}\"\nlog_every = 100\n"
        );
        let cfg = deer::config::Config::parse(&text, &[]).unwrap();
        let s = deer::train::start::train(&cfg, &out.join(backend))
            .unwrap()
            .summary;
        assert_eq!(s.env_steps, 1300);
        let dir = std::path::PathBuf::from(&s.run_dir);
        let device = std::fs::read_to_string(dir.join("device.txt")).unwrap();
        assert!(
            device.contains(&format!("priority refresh: priority_backend = {backend}")),
            "{device}"
        );
        (s, dir)
    };
    let (gs, gdir) = run("gpu");
    let (cs, cdir) = run("cpu");
    let backend = |s: &deer::train::summary::Summary| s.priority_sweeps.clone().unwrap();
    assert!(backend(&gs).starts_with("gpu ("), "{gs:?}");
    assert_eq!(backend(&cs), "cpu");
    // identical up to the first refresh (step 202): the two paths' priorities for the same buffer
    let (g, c) = (priority_log(&gdir, 202), priority_log(&cdir, 202));
    assert_eq!(g.len(), 202);
    assert_eq!(g.len(), c.len());
    for (gr, cr) in g.iter().zip(&c) {
        assert_eq!(gr[..4], cr[..4], "slot, step, phase, regime");
        for k in 4..8 {
            let e = (gr[k] - cr[k]).abs() / cr[k].abs().max(1.0);
            assert!(e <= BOUND, "column {k}: gpu {} cpu {} (row {gr:?})", gr[k], cr[k]);
        }
    }
    // after the wrap: a full buffer's log from the GPU path
    assert_eq!(priority_log(&gdir, 1300).len(), 1000);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn bench_priorities_prints_its_figures_and_refuses_bad_input() {
    // the CPU path always runs; the GPU path where an adapter exists (it checks itself against the CPU)
    let mut backends = vec!["cpu"];
    if context().is_some() {
        backends.push("gpu");
    }
    for backend in backends {
        let o = deer_cli(&[
            "bench",
            "priorities",
            "--task",
            "hopper-v4",
            "--capacity",
            "600",
            "--backend",
            backend,
            "--repeats",
            "1",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        for key in ["transitions_per_s", "sweep_ms", "flops_per_sweep", "gflops"] {
            assert!(j[key].as_f64().unwrap() > 0.0, "{backend}: {key} in {j}");
        }
        assert!(
            j["adapter"]["name"].is_string() && j["adapter"]["type"].is_string(),
            "{j}"
        );
        // Hopper (11 obs, 3 actions), [256, 256]: the actor (mean and log-std heads) + 6 critics,
        // 2 flops per multiply-add
        let critic = 14 * 256 + 256 * 256 + 256;
        let actor = 11 * 256 + 256 * 256 + 2 * 256 * 3;
        assert_eq!(
            j["flops_per_sweep"].as_f64().unwrap(),
            (2 * 600 * (actor + 6 * critic)) as f64
        );
        if backend == "gpu" {
            assert!(j["check_vs_cpu"]["max_err_doe"].as_f64().unwrap() <= BOUND, "{j}");
            assert!(
                j["check_vs_cpu"]["max_err_leaf"].as_f64().unwrap() <= BOUND,
                "{j}"
            );
        }
    }
    let o = deer_cli(&["bench", "priorities", "--backend", "auto"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--backend must be gpu or cpu"));
    let o = deer_cli(&["bench", "priorities", "--capacity", "0", "--backend", "cpu"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("--capacity"));
    let o = deer_cli(&[
        "train",
        "--config",
        "configs/quick/hopper-deer.toml",
        "--priority-backend",
        "tpu",
    ]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("auto") && e.contains("gpu") && e.contains("cpu"),
        "{e}"
    );
}

#[test]
fn a_buffer_over_the_binding_limit_is_split_into_chunks() {
    let Some(mut ctx) = context() else { return };
    // pretend the adapter binds at most 40 KiB per storage buffer: Hopper rows are 31 floats, so
    // 330 rows per chunk and 4 chunks for 1000 rows
    ctx.limits.max_storage_buffer_binding_size = 40 * 1024;
    let s = Task::Hopper.spec();
    let n = nets(4, s.obs_dim, s.act_dim, &[64, 64], true, true);
    let data = Data::new(4, 1000, s.obs_dim, s.act_dim, 0);
    let rule = PriorityParams {
        boundary: Some(600),
        ..TD_ONLY
    };
    let g = check(
        ctx,
        "40 KiB bindings",
        &n,
        &data,
        1000,
        &rule,
        GpuRefreshOptions::default(),
    );
    assert_eq!(g.chunks(), 4);
}

/// burn's wgpu backend trains as flex does: SAC and TD3 agents with the same starting weights (the
/// flex agent's, through a checkpoint), the same batches and the same random streams give losses and
/// weights within a float tolerance after 200 gradient steps (lavapipe in CI; the GPU's f32 sums run
/// in another order, so the two drift apart slowly, not at once).
#[test]
fn wgpu_training_matches_flex() {
    use burn::prelude::Device;
    use deer::agent::{ActionScale, Agent, AgentConfig, Algo};
    use deer::replay::{Batch, TrainBatch};
    if context().is_none() {
        return;
    }
    let dir = std::env::temp_dir().join(format!("deer-wgpu-train-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for algo in [Algo::Sac, Algo::Td3] {
        let cfg = AgentConfig {
            algo,
            hidden: vec![32, 32],
            batch_size: 32,
            ..AgentConfig::default()
        };
        let scale = ActionScale::from_bounds(&[[-1.0, 1.0], [-0.5, 2.0]]);
        let mut cpu = Agent::new(&cfg, 3, scale.clone(), &Device::flex(), 5).unwrap();
        let mut gpu = Agent::new(&cfg, 3, scale, &Device::wgpu(Default::default()), 5).unwrap();
        let path = dir.join(format!("{algo:?}.bin"));
        let mut w = deer::checkpoint::Writer::new();
        cpu.save(&mut w).unwrap();
        w.save(&path).unwrap();
        gpu.load(&deer::checkpoint::Reader::open(&path).unwrap()).unwrap();
        assert_eq!(cpu.flat_params(), gpu.flat_params(), "{algo:?}: same start");
        let (mut data_rng, mut r1, mut r2) = (Rng::new(1, 1), Rng::new(2, 2), Rng::new(2, 2));
        let tb = vec![TrainBatch::whole(32)];
        let (mut worst_loss, mut steps) = (0f64, 0);
        for _ in 0..200 {
            let mut v =
                |k: usize| -> Vec<f32> { (0..k).map(|_| data_rng.uniform_range(-1.0, 1.0) as f32).collect() };
            let b = Batch {
                obs: v(96),
                action: v(64),
                reward: v(32),
                next_obs: v(96),
                done: vec![0.0; 32],
            };
            let (a, g) = (
                cpu.update(&tb, std::slice::from_ref(&b), &mut r1).unwrap(),
                gpu.update(&tb, std::slice::from_ref(&b), &mut r2).unwrap(),
            );
            let rel = |x: f32, y: f32| ((x - y).abs() / x.abs().max(1.0)) as f64;
            worst_loss = worst_loss.max(rel(a.qf_loss(), g.qf_loss()));
            if let (Some(x), Some(y)) = (a.actor_loss, g.actor_loss) {
                worst_loss = worst_loss.max(rel(x, y));
            }
            steps += 1;
        }
        let (pc, pg) = (cpu.flat_params(), gpu.flat_params());
        let worst_w = pc
            .iter()
            .zip(&pg)
            .map(|(x, y)| (x - y).abs() as f64)
            .fold(0.0, f64::max);
        eprintln!(
            "{algo:?}: {steps} steps, largest loss difference {worst_loss:.2e} (relative), weight {worst_w:.2e} (absolute)"
        );
        assert!(worst_loss < 1e-5, "{algo:?}: losses differ by {worst_loss:.2e}");
        assert!(worst_w < 1e-5, "{algo:?}: weights differ by {worst_w:.2e}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
