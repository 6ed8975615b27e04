//! What a run directory holds: the name of every file `deer train` writes into it, in one place
//! (docs/training.md describes each). Every reader and writer takes its names from here.

/// The run directory's layout version, recorded by every start (`provenance.jsonl`'s `format`): 1
/// is deer 0.1's (these names, logs read by their header's column names, summary.json with the seed
/// and settings the run finished under). A reader that meets a newer version refuses the run by name.
pub const FORMAT: u32 = 1;

/// The run's resolved config (rewritten when a resume changes total_steps or train.*).
pub const CONFIG: &str = "config.toml";
/// The latest checkpoint (the one before it is kept beside it as `checkpoint.bin.prev`).
pub const CHECKPOINT: &str = "checkpoint.bin";
/// The run's identity (a checkpoint records the same id).
pub const RUN_ID: &str = "run_id";
/// The summary written when a segment ends (finished or interrupted).
pub const SUMMARY: &str = "summary.json";
/// The latest and the best-evaluated policy, for `deer eval` and numpy.
pub const POLICY: &str = "policy.safetensors";
pub const BEST_POLICY: &str = "best_policy.safetensors";
/// The logs.
pub const EPISODES: &str = "episodes.csv";
pub const METRICS: &str = "metrics.csv";
pub const EVAL: &str = "eval.csv";
pub const DETECTOR: &str = "detector.csv";
pub const REWARDS: &str = "rewards.csv";
/// One line per start (fresh, resume, branch): the build that ran it.
pub const PROVENANCE: &str = "provenance.jsonl";
/// The device and the priority-refresh backend of the latest start.
pub const DEVICE: &str = "device.txt";
/// A branch's trunk and branch point.
pub const BRANCH: &str = "branch.txt";
/// DEER's priority logs (`priority_log`'s names).
pub const PRIORITIES: &str = "priorities";
/// The lock of the process writing the run (`lock::DirLock`).
pub const LOCK: &str = ".lock";
/// The start of a TensorBoard event file's name (`events.out.tfevents.<time>.<host>`).
pub const TFEVENTS_PREFIX: &str = "events.out.tfevents.";

/// A priority log's file name under `PRIORITIES`: `step_<global step>.csv`.
pub fn priority_log(step: u64) -> String {
    format!("step_{step}.csv")
}

/// The step of a priority log's file name (`priority_log`'s inverse; None: not one).
pub fn priority_log_step(name: &str) -> Option<u64> {
    name.strip_prefix("step_")?.strip_suffix(".csv")?.parse().ok()
}
/// DEER's and the timing control's post-change share of every batch once a scheduled change is in
/// force (`ShareRow`s), and the identity (seed, task, schedule, trunk) of the run that wrote it.
pub const SHARE: &str = "share.csv";
pub const SHARE_ID: &str = "share.json";
/// The timing control's copy of its paired DEER run's `share.csv` and `share.json`.
pub const SHARE_TRACE: &str = "share_trace.csv";
pub const SHARE_TRACE_ID: &str = "share_trace.json";

/// Create `out/<task>__<label>__s<seed>__<unix time>/` (label: `random` for `deer collect`,
/// `<algo>__<sampler>[suffix]` for `deer train`; `-2`, `-3`, ... appended when another run took the
/// name in the same second) and lock it; the caller writes into it.
pub(crate) fn create(
    out: &std::path::Path,
    task: &str,
    seed: u64,
    label: &str,
) -> anyhow::Result<(std::path::PathBuf, crate::lock::DirLock)> {
    let time = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)?
        .as_secs();
    crate::lock::create_unique(out, &format!("{task}__{label}__s{seed}__{time}"))
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_priority_log_s_name_gives_its_step_back_and_nothing_else_does() {
        assert_eq!(
            super::priority_log_step(&super::priority_log(499_000)),
            Some(499_000)
        );
        for other in [
            "step_.csv",
            "step_12.csv.tmp",
            "steps_12.csv",
            "step_x.csv",
            "12.csv",
        ] {
            assert_eq!(super::priority_log_step(other), None, "{other}");
        }
    }
}
