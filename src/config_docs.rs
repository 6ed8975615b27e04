//! One line per config key (`deer config show`), with its source: the paper (section or equation),
//! CleanRL (the agents' defaults), a baseline's own code, or "extension" for what this trainer adds
//! where the paper is silent. A test checks that every key of the resolved config has a line.

/// (dotted key, description). Keys under `env.changes` are per entry.
pub const KEY_DOCS: &[(&str, &str)] = &[
    (
        "seed",
        "experiment seed; every env copy, policy and sampler derives its stream from it",
    ),
    (
        "total_steps",
        "env steps in all (summed over copies), CleanRL's total_timesteps (required)",
    ),
    (
        "env.task",
        "ant-v4 | half-cheetah-v4 | hopper-v4 | inverted-double-pendulum-v4 (required)",
    ),
    ("env.num_envs", "env copies stepped together (the paper: 1)"),
    ("env.threads", "threads stepping the copies (0: one per core)"),
    (
        "env.apply",
        "when a change reaches a copy: boundary (its next episode) | immediate (extension)",
    ),
    (
        "env.changes.at_step",
        "global env step of a physics change (the paper: half of total_steps)",
    ),
    (
        "env.changes.friction_scale",
        "sliding friction x this from then on (paper section 3.1; up to 100)",
    ),
    (
        "env.changes.damping_scale",
        "joint damping x this from then on (paper section 3.1; per-task maximum)",
    ),
    ("agent.algo", "sac | td3 (paper section 3.1)"),
    (
        "agent.hidden",
        "hidden layer widths of actor and critics (the paper: [256, 256])",
    ),
    ("agent.actor_lr", "actor learning rate, Adam (the paper: 1e-3)"),
    ("agent.critic_lr", "critic learning rate, Adam (the paper: 1e-3)"),
    ("agent.gamma", "discount factor (the paper: 0.99)"),
    (
        "agent.tau",
        "Polyak factor of the target networks (CleanRL: 0.005)",
    ),
    (
        "agent.batch_size",
        "transitions per gradient step (the paper: 256)",
    ),
    (
        "agent.policy_frequency",
        "actor (and TD3 target) update every this many critic updates (CleanRL: 2)",
    ),
    (
        "agent.target_network_frequency",
        "SAC: target critic update every this many updates (CleanRL: 1)",
    ),
    ("agent.alpha", "SAC: initial entropy temperature (CleanRL: 0.2)"),
    (
        "agent.autotune",
        "SAC: tune the temperature towards target_entropy (CleanRL: true)",
    ),
    (
        "agent.alpha_lr",
        "SAC: temperature learning rate (CleanRL: the q learning rate)",
    ),
    (
        "agent.target_entropy",
        "SAC: target entropy (default -act_dim, CleanRL)",
    ),
    (
        "agent.policy_noise",
        "TD3: target smoothing noise, fraction of the action scale (CleanRL: 0.2)",
    ),
    (
        "agent.noise_clip",
        "TD3: clip of the smoothing noise (CleanRL: 0.5)",
    ),
    (
        "agent.exploration_noise",
        "TD3: exploration noise, fraction of the action scale (CleanRL: 0.1)",
    ),
    ("replay.capacity", "transitions the buffer holds (the paper: 1e6)"),
    // after the registry's list of samplers (`doc_of`), of its last one, deer-flat
    (
        "replay.sampler",
        "DEER's part masses, uniform inside each part: the study's mechanism control",
    ),
    (
        "replay.per.alpha",
        "priority exponent of Eq. 17 (PER's 0.6), for PER and DEER",
    ),
    (
        "replay.per.beta_start",
        "IS exponent of Eq. 18 at the start, annealed linearly (PER: 0.4; = beta_end: fixed)",
    ),
    ("replay.per.beta_end", "IS exponent at the end (PER: 1.0)"),
    ("replay.per.eps", "added to |TD| so no priority is 0 (PER)"),
    (
        "replay.per.is_normalisation",
        "Eq. 18's max_i w_i over the batch | the buffer (both in public PER code) | mean: the batch mean (extension)",
    ),
    ("replay.la3p.alpha", "LA3P's priority exponent (its code: 0.4)"),
    (
        "replay.la3p.min_priority",
        "LA3P's priority floor max(|td|, this) (its code: 1)",
    ),
    (
        "replay.la3p.prioritized_fraction",
        "LA3P's share of a batch drawn by priority (its code: 0.5)",
    ),
    (
        "replay.la3p.inverse_eps",
        "LA3P's inverse priorities 1 / (p + this)",
    ),
    (
        "replay.deer.oracle",
        "DEER told the true change points: env.changes' steps instead of the detector's declarations (extension)",
    ),
    (
        "replay.deer.snapshot",
        "Q_{i-1} of Eq. 10: change-point (the paper's T_{i-1}) | declaration (extension)",
    ),
    (
        "replay.deer.scale",
        "what Eqs. 15-16's sigmoids see: none (raw DoE, |TD|; the paper) | median-td (DoE / s, |TD| / s, s the buffer's median |TD| at each refresh; extension)",
    ),
    (
        "replay.deer.priority_refresh_every",
        "full |TD|/DoE refresh every this many env steps, and at each change (extension)",
    ),
    (
        "replay.deer.refresh_chunk",
        "transitions per forward pass of a refresh",
    ),
    (
        "replay.deer.eps",
        "added to every DEER priority so none is 0 (Eqs. 15-16 can be 0)",
    ),
    (
        "replay.deer.priority_log_steps",
        "write the held leaves at these env steps (priorities/step_N.csv, Fig. 7)",
    ),
    (
        "replay.deer.priority_log_after_change",
        "the same log this many env steps after each declaration",
    ),
    (
        "replay.deer.priority_log_fresh",
        "add what a fresh refresh would give to each priority log",
    ),
    (
        "replay.deer.detector.window",
        "window size m of Eqs. 12-14 (the paper: 500)",
    ),
    (
        "replay.deer.detector.segments",
        "samples per window (the paper: 10 of 50 rewards)",
    ),
    (
        "replay.deer.detector.threshold",
        "mu: declare a change when S >= mu (not given in the paper; 0 < mu < ln 2)",
    ),
    (
        "replay.deer.detector.score_every",
        "score every this many rewards (extension: the paper scores online)",
    ),
    (
        "replay.deer.detector.hidden",
        "classifier hidden layers (the paper: [100, 100])",
    ),
    (
        "replay.deer.detector.lr",
        "classifier Adam learning rate (extension; roerich uses 0.1)",
    ),
    ("replay.deer.detector.l2", "classifier L2 penalty (roerich: 1.0)"),
    (
        "replay.deer.detector.max_iter",
        "classifier iterations at most (the paper: 50)",
    ),
    (
        "replay.deer.detector.quantiles",
        "features per segment: this many quantiles (0: the raw rewards) (extension)",
    ),
    (
        "replay.deer.detector.arm",
        "when a score may declare: always (the paper) | after (default, measured: docs/deer.md) | plateau | first (keep a declaration until the return recovers) (extensions)",
    ),
    (
        "replay.deer.detector.arm_after",
        "arm = after | first: rewards before a first declaration (after: and after each one; 3000: past the start of learning)",
    ),
    (
        "replay.deer.detector.first_hold",
        "arm = first: re-arm after this many rewards even if the return has not recovered (0: only on recovery)",
    ),
    (
        "replay.deer.detector.plateau_window",
        "arm = plateau: rewards per block of the flatness test",
    ),
    (
        "replay.deer.detector.plateau_tolerance",
        "arm = plateau: largest relative change of the mean between blocks",
    ),
    (
        "train.learning_starts",
        "env steps of random actions before learning (CleanRL: 5000)",
    ),
    (
        "train.replay_ratio",
        "gradient steps per env step, 0 to 1000 (CleanRL: 1)",
    ),
    (
        "train.device",
        "auto | cpu (burn's flex) | wgpu (auto: wgpu only on a real GPU)",
    ),
    (
        "train.priority_backend",
        "DEER's refreshes: auto | gpu (WGSL) | cpu",
    ),
    (
        "train.log_every",
        "a metrics.csv row and TensorBoard scalars every this many env steps",
    ),
    (
        "train.eval_every",
        "deterministic evaluation every this many env steps (0: never)",
    ),
    ("train.eval_episodes", "episodes per evaluation, at most 1000"),
    (
        "train.eval_video",
        "the first evaluation episode as an animated GIF in TensorBoard (tag `videos` as CleanRL; needs EGL)",
    ),
    (
        "train.checkpoint_every",
        "checkpoint (and policy.safetensors) every this many env steps (0: only at stops)",
    ),
    (
        "train.log_rewards",
        "write rewards.csv, the detector's input stream (for deer detect and --branch)",
    ),
];

/// Every key's line: those above, then each sampler table's from its own file
/// (`replay::sampler::SECTIONS`).
pub fn key_docs() -> impl Iterator<Item = &'static (&'static str, &'static str)> {
    let sections = crate::replay::sampler::SECTIONS.iter();
    KEY_DOCS.iter().chain(sections.flat_map(|s| s.docs.iter()))
}

/// A key's description; `replay.sampler`'s begins with the samplers of the registry
/// (`replay::sampler`), each named once there.
fn doc_of(key: &str) -> Option<String> {
    let doc = key_docs().find(|d| d.0 == key)?.1;
    Some(match key {
        "replay.sampler" => format!("{} ({doc})", crate::replay::SamplerKind::choices()),
        _ => doc.to_string(),
    })
}

/// The resolved config as TOML, each key with its one-line description; a documented key the
/// config leaves unset (an optional one, such as `agent.target_entropy`) is listed, commented out,
/// at the end of its table.
pub fn annotated(cfg: &crate::config::Config) -> String {
    let toml = cfg.to_toml();
    let mut table = String::new();
    let mut present: Vec<String> = Vec::new();
    let mut out = String::new();
    let unset = |table: &str, present: &[String], out: &mut String| {
        for (key, doc) in key_docs() {
            let (t, k) = key.rsplit_once('.').unwrap_or(("", key));
            if t == table && !present.iter().any(|p| p == key) && !key.starts_with("env.changes.") {
                out.push_str(&format!("# {k} = (unset)  # {doc}\n"));
            }
        }
    };
    for line in toml.lines() {
        let t = line.trim();
        if t.starts_with('[') {
            unset(&table, &present, &mut out);
            table = t.trim_matches(|c| c == '[' || c == ']').to_string();
            out.push_str(line);
            out.push('\n');
            continue;
        }
        match t.split_once(" = ") {
            Some((k, _)) => {
                let key = if table.is_empty() {
                    k.to_string()
                } else {
                    format!("{table}.{k}")
                };
                match doc_of(&key) {
                    Some(doc) => out.push_str(&format!("{line}  # {doc}\n")),
                    None => out.push_str(&format!("{line}\n")),
                }
                present.push(key);
            }
            None => {
                out.push_str(line);
                out.push('\n');
            }
        }
    }
    unset(&table, &present, &mut out);
    out
}

/// Keys of the resolved config that have no description (for the test).
pub fn undocumented(cfg: &crate::config::Config) -> Vec<String> {
    let toml = cfg.to_toml();
    let mut table = String::new();
    let mut missing = Vec::new();
    for t in toml.lines().map(str::trim) {
        if t.starts_with('[') {
            table = t.trim_matches(|c| c == '[' || c == ']').to_string();
        } else if let Some((k, _)) = t.split_once(" = ") {
            let key = if table.is_empty() {
                k.to_string()
            } else {
                format!("{table}.{k}")
            };
            if !key_docs().any(|d| d.0 == key) {
                missing.push(key);
            }
        }
    }
    missing
}
