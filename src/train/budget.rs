//! What a run will allocate, estimated from its config before anything large is allocated, and
//! checked against the memory the machine has (so an impossible size is a clear error, not an
//! allocator abort halfway through building the run).

use anyhow::Result;

use crate::config::Config;
use crate::replay::{ReplayBuffer, SumTree};

/// Multiply-adds of an MLP `input -> hidden... -> output`: its weight count (biases aside).
fn weights(input: usize, hidden: &[usize], output: usize) -> u64 {
    let mut dims = vec![input as u64];
    dims.extend(hidden.iter().map(|&h| h as u64));
    dims.push(output as u64);
    dims.windows(2)
        .map(|w| w[0].saturating_mul(w[1]) + w[1])
        .fold(0, u64::saturating_add)
}

/// The run's main allocations, in bytes, by part.
pub fn plan(cfg: &Config) -> Result<Vec<(&'static str, u64)>> {
    let spec = cfg.env.task.spec();
    let (od, ad, cap) = (spec.obs_dim, spec.act_dim, cfg.replay.capacity);
    let h = &cfg.agent.hidden;
    let critic = 2 * weights(od + ad, h, 1);
    let actor = weights(
        od,
        h,
        if cfg.agent.algo == crate::agent::Algo::Sac {
            2 * ad
        } else {
            ad
        },
    );
    let deer = cfg.replay.sampler.is_deer();
    // online and target copies, Adam's two moments, a gradient; DEER's critic ring and snapshot
    let copies = 5 + if deer {
        cfg.replay
            .deer
            .detector
            .window
            .div_ceil(cfg.replay.deer.detector.score_every) as u64
            + 3
    } else {
        0
    };
    let nets = 4u64.saturating_mul(
        critic
            .saturating_mul(copies)
            .saturating_add(actor.saturating_mul(5)),
    );
    let widest = h.iter().copied().max().unwrap_or(1) as u64;
    let activations = 4 * 16 * (cfg.agent.batch_size as u64).saturating_mul(widest);
    let trees = cfg.replay.sampler.trees() as u64;
    let model = crate::env::sim::load_model(spec)?;
    let per_copy = (model.narena() as u64)
        .saturating_add(model.nbuffer() as u64)
        .saturating_add(1 << 16);
    Ok(vec![
        (
            "replay buffer (replay.capacity)",
            ReplayBuffer::bytes_for(cap, od, ad) as u64,
        ),
        ("priority trees", trees * SumTree::bytes_for(cap)),
        ("DEER's per-slot caches", if deer { 12 * cap as u64 } else { 0 }),
        (
            "DEER's change detector (replay.deer.detector.hidden)",
            if deer {
                cfg.replay.deer.detector.score_bytes()
            } else {
                0
            },
        ),
        ("networks (agent.hidden)", nets.saturating_add(activations)),
        (
            "env copies (env.num_envs)",
            per_copy.saturating_mul(cfg.env.num_envs as u64),
        ),
    ])
}

/// Refuse a config whose allocations would not fit in the memory available now.
pub fn check(cfg: &Config) -> Result<()> {
    crate::mem::check_fits("this run", &plan(cfg)?)
}
