//! The training loop: collect from the vector env, store, sample, update, feed priorities back.

use std::collections::VecDeque;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde_json::json;

use super::log::{Csv, Progress};
use crate::agent::{ActionScale, Agent, device};
use crate::config::Config;
use crate::env::{Env, PhysicsSchedule, StepBatch, VecEnv, random_actions};
use crate::replay::{Batch, ReplayBuffer, Sampler};
use crate::rng::Rng;

/// Wall time spent in each part of the loop.
#[derive(Default)]
struct Timers {
    env: Duration,
    sample: Duration,
    update: Duration,
}

/// Mean deterministic return over `episodes` episodes of a fresh copy (same physics schedule phase
/// as now, its own seed stream).
fn evaluate(
    cfg: &Config,
    agent: &mut Agent,
    schedule: &PhysicsSchedule,
    phase: usize,
    episodes: usize,
    seed: u64,
) -> Result<f64> {
    let mut env = Env::new(cfg.env.task)?;
    env.set_physics(schedule.scale(phase));
    let mut rng = Rng::new(seed, 0xE7A1);
    let mut total = 0.0;
    for _ in 0..episodes {
        env.reset(&mut rng);
        loop {
            let obs: Vec<f32> = env.observation().iter().map(|&x| x as f32).collect();
            let a: Vec<f64> = agent
                .act(&obs, 1, false, &mut rng)
                .iter()
                .map(|&x| x as f64)
                .collect();
            let o = env.step(&a)?;
            total += o.reward;
            if o.terminated || o.truncated {
                break;
            }
        }
    }
    Ok(total / episodes as f64)
}

pub fn train(cfg: &Config, out: &Path) -> Result<serde_json::Value> {
    let chosen = device::choose(cfg.train.device)?;
    eprintln!("device: {} ({})", chosen.kind, chosen.reason);
    let dir = crate::collect::make_run_dir(
        out,
        cfg,
        &format!("{}__{}", cfg.agent.algo.name(), cfg.replay.sampler.name()),
    )?;
    std::fs::write(
        dir.join("device.txt"),
        format!("{}\n{}\n", chosen.kind, chosen.reason),
    )?;
    let schedule = cfg.env.schedule()?;
    let mut vec = VecEnv::new(
        cfg.env.task,
        cfg.env.num_envs,
        cfg.seed,
        cfg.env.threads,
        schedule.clone(),
    )?;
    let spec = vec.spec();
    let probe = Env::new(cfg.env.task)?;
    let scale = ActionScale::from_bounds(&probe.action_bounds());
    let mut agent = Agent::new(&cfg.agent, spec.obs_dim, scale, &chosen.device, cfg.seed)?;
    let mut buffer = ReplayBuffer::new(cfg.replay.capacity, spec.obs_dim, spec.act_dim)?;
    let mut sampler = Sampler::new(&cfg.replay)?;
    let (mut act_rng, mut sample_rng, mut update_rng) = (
        Rng::new(cfg.seed, 3),
        Rng::new(cfg.seed, 4),
        Rng::new(cfg.seed, 5),
    );

    let mut episodes = Csv::create(
        &dir.join("episodes.csv"),
        "global_step,env_id,return,length,phase",
    )?;
    let mut metrics = Csv::create(
        &dir.join("metrics.csv"),
        "global_step,critic_loss,actor_loss,alpha,mean_q,env_steps_per_s,grad_steps_per_s",
    )?;
    let mut evals = Csv::create(&dir.join("eval.csv"), "global_step,mean_return,episodes,phase")?;
    let mut progress = Progress::new(cfg.total_steps);
    let mut recent: VecDeque<f64> = VecDeque::new();
    let (mut n_episodes, mut grad_steps, mut owed) = (0u64, 0u64, 0.0f64);
    let mut timers = Timers::default();
    let mut step_batch = StepBatch::default();
    let mut data: Vec<Batch> = Vec::new();
    let mut last = None;
    let (mut next_log, mut next_eval) = (cfg.train.log_every, cfg.train.eval_every);
    let t0 = Instant::now();
    let n = vec.num_envs();

    while vec.global_step() < cfg.total_steps {
        let obs = vec.obs().to_vec();
        let actions = if vec.global_step() < cfg.train.learning_starts {
            random_actions(&probe, n, 1, &mut act_rng).remove(0)
        } else {
            agent.act(&obs, n, true, &mut act_rng)
        };
        let te = Instant::now();
        vec.step(&actions, &mut step_batch)?;
        timers.env += te.elapsed();
        let ids = buffer.push_step(&obs, &actions, &step_batch, vec.global_step())?;
        sampler.on_insert(&buffer, ids)?;
        for e in &step_batch.episodes {
            episodes.row(&[
                vec.global_step().to_string(),
                e.env_id.to_string(),
                e.ret.to_string(),
                e.len.to_string(),
                e.phase.to_string(),
            ])?;
            recent.push_back(e.ret);
            if recent.len() > 20 {
                recent.pop_front();
            }
            n_episodes += 1;
        }

        if vec.global_step() > cfg.train.learning_starts {
            owed += cfg.train.replay_ratio * n as f64;
            let progress_frac = vec.global_step() as f64 / cfg.total_steps as f64;
            while owed >= 1.0 {
                owed -= 1.0;
                let ts = Instant::now();
                let batches =
                    sampler.sample(&buffer, cfg.agent.batch_size, progress_frac, &mut sample_rng)?;
                data.resize_with(batches.len(), Batch::default);
                for (b, d) in batches.iter().zip(data.iter_mut()) {
                    buffer.gather(&b.sample.slots, d);
                }
                timers.sample += ts.elapsed();
                let tu = Instant::now();
                let stats = agent
                    .update(&batches, &data[..batches.len()], &mut update_rng)
                    .with_context(|| format!("update at global step {}", vec.global_step()))?;
                timers.update += tu.elapsed();
                let ts = Instant::now();
                for (b, td) in batches.iter().zip(&stats.abs_td) {
                    if b.update_priorities && !td.is_empty() {
                        sampler.update(&buffer, &b.sample.ids, td)?;
                    }
                }
                timers.sample += ts.elapsed();
                grad_steps += 1;
                // the actor trains every policy_frequency updates: keep its latest loss for the log
                let actor_loss = stats.actor_loss.or(last
                    .as_ref()
                    .and_then(|l: &crate::agent::UpdateStats| l.actor_loss));
                last = Some(crate::agent::UpdateStats { actor_loss, ..stats });
            }
        }

        let step = vec.global_step();
        let secs = t0.elapsed().as_secs_f64();
        let mean_return = (!recent.is_empty()).then(|| recent.iter().sum::<f64>() / recent.len() as f64);
        if step >= next_log {
            next_log += cfg.train.log_every;
            let (cl, al, alpha, q) = match &last {
                Some(s) => (
                    s.critic_loss.to_string(),
                    s.actor_loss.map_or(String::new(), |a| a.to_string()),
                    s.alpha.to_string(),
                    s.mean_q.to_string(),
                ),
                None => Default::default(),
            };
            metrics.row(&[
                step.to_string(),
                cl,
                al,
                alpha,
                q,
                format!("{:.1}", step as f64 / secs),
                format!("{:.1}", grad_steps as f64 / secs),
            ])?;
            episodes.flush()?;
            metrics.flush()?;
        }
        if cfg.train.eval_every > 0 && step >= next_eval {
            next_eval += cfg.train.eval_every;
            let phase = *vec.phases().iter().max().unwrap_or(&0) as usize;
            let r = evaluate(
                cfg,
                &mut agent,
                &schedule,
                phase,
                cfg.train.eval_episodes,
                cfg.seed ^ step,
            )?;
            evals.row(&[
                step.to_string(),
                r.to_string(),
                cfg.train.eval_episodes.to_string(),
                phase.to_string(),
            ])?;
            evals.flush()?;
        }
        progress.update(
            step,
            step as f64 / secs,
            mean_return,
            *vec.phases().iter().max().unwrap_or(&0),
        );
    }
    progress.finish();
    episodes.flush()?;
    metrics.flush()?;
    let secs = t0.elapsed().as_secs_f64();
    let mean_return = (!recent.is_empty()).then(|| recent.iter().sum::<f64>() / recent.len() as f64);
    Ok(json!({
        "run_dir": dir.display().to_string(),
        "task": cfg.env.task.name(),
        "algo": cfg.agent.algo.name(),
        "sampler": cfg.replay.sampler.name(),
        "device": chosen.kind,
        "env_steps": vec.global_step(),
        "grad_steps": grad_steps,
        "episodes": n_episodes,
        "mean_return_last_20": mean_return,
        "wall_s": secs,
        "env_steps_per_s": vec.global_step() as f64 / secs,
        "grad_steps_per_s": grad_steps as f64 / secs,
        "time_s": {"env": timers.env.as_secs_f64(), "sample_and_priorities": timers.sample.as_secs_f64(), "update": timers.update.as_secs_f64()},
    }))
}
