//! Checkpoints and `deer train --resume`: a run stopped by Ctrl-C (or killed outright) and resumed
//! writes the same episodes.csv as one that ran straight through; bad resume requests are refused.

use std::path::{Path, PathBuf};
use std::process::{Child, Output};
use std::time::{Duration, Instant};

mod common;
use common::{deer, tmp};

fn config(dir: &Path, task: &str, algo: &str, sampler: &str, total: u64) -> PathBuf {
    let body = format!(
        "seed = 11\ntotal_steps = {total}\n[env]\ntask = \"{task}\"\nnum_envs = 2\n\
         [[env.changes]]\nat_step = {half}\n{friction}damping_scale = 2.0\n\
         [agent]\nalgo = \"{algo}\"\nhidden = [32, 32]\nbatch_size = 32\n\
         [replay]\ncapacity = 1500\nsampler = \"{sampler}\"\n\
         [train]\nlearning_starts = 300\ndevice = \"cpu\"\nlog_every = 200\ncheckpoint_every = 600\n\
         eval_every = 1000\neval_episodes = 1\n\
         [replay.deer]\npriority_refresh_every = 400\nsnapshot = \"{snapshot}\"\n\
         [replay.deer.detector]\nwindow = 100\nscore_every = 10\nthreshold = 0.1\narm = \"always\"\n",
        half = total / 2,
        // IDP's geoms never touch: a friction change there is refused (it could not act)
        friction = if task.starts_with("inverted") {
            ""
        } else {
            "friction_scale = 1.5\n"
        },
        // "deer" keeps the ring of critic copies for the change-point snapshot; the ablation runs
        // snapshot at the declaration (both, and the per-slot caches, are checkpointed)
        snapshot = if sampler == "deer" {
            "change-point"
        } else {
            "declaration"
        },
    );
    let p = dir.join("c.toml");
    std::fs::write(&p, body).unwrap();
    p
}

fn only_run_dir(out: &Path) -> PathBuf {
    let dirs: Vec<PathBuf> = std::fs::read_dir(out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    assert_eq!(dirs.len(), 1, "{dirs:?}");
    dirs[0].clone()
}

fn finished(o: Output) -> Output {
    assert!(
        o.status.success(),
        "deer failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// Start a training run and stop it with `signal` once its first periodic checkpoint exists.
fn start_and_stop(cfg: &Path, out: &Path, signal: libc::c_int) -> (PathBuf, Output) {
    let child: Child = deer()
        .args(["train", "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    let dir = loop {
        if let Ok(mut rd) = std::fs::read_dir(out)
            && let Some(Ok(e)) = rd.next()
            && e.path().join("checkpoint.bin").is_file()
        {
            break e.path();
        }
        assert!(t.elapsed() < Duration::from_secs(300), "no checkpoint appeared");
        std::thread::sleep(Duration::from_millis(5));
    };
    // SAFETY: plain kill(2) on our own child.
    unsafe {
        libc::kill(child.id() as libc::pid_t, signal);
    }
    (dir, child.wait_with_output().unwrap())
}

fn count_occurrences(hay: &[u8], needle: &[u8]) -> usize {
    hay.windows(needle.len()).filter(|w| *w == needle).count()
}

fn episodes(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("episodes.csv")).unwrap()
}

/// `deer report`'s Table 2 wall time per env step of one run directory (ms).
fn table2_wall_ms(root: &Path, run: &Path, name: &str) -> f64 {
    let out = root.join(name);
    finished(
        deer()
            .arg("report")
            .arg(run)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap(),
    );
    let csv = std::fs::read_to_string(out.join("table2_time_per_step.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let row: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "wall").unwrap();
    row[col].parse().unwrap()
}

/// Table 2 of a stopped and resumed run divides the wall time of both segments by the env steps of
/// both (a resumed run once divided the total by the last segment's steps only). (Its size against
/// the uninterrupted run's wall time is not compared: that is a timing, which a loaded machine skews.)
fn table2_counts_every_segment(
    root: &Path,
    first: &serde_json::Value,
    whole: &serde_json::Value,
    resumed: &Path,
) {
    let (w1, w) = (
        first["wall_s"].as_f64().unwrap(),
        whole["wall_s"].as_f64().unwrap(),
    );
    let steps1 = first["env_steps"].as_u64().unwrap();
    assert!(
        w > w1,
        "the resumed summary's wall_s {w} does not include the first segment's {w1}"
    );
    assert_eq!(whole["segment_env_steps"].as_u64().unwrap(), 3000 - steps1);
    let got = table2_wall_ms(root, resumed, "report-resumed");
    let want = w / 3000.0 * 1e3;
    assert!(
        (got - want).abs() <= 1e-9 * want,
        "Table 2 wall {got} ms/step, want {want}"
    );
}

fn interrupted_equals_uninterrupted(task: &str, algo: &str, sampler: &str, signal: libc::c_int) {
    let root = tmp(&format!("{task}-{algo}-{sampler}-{signal}"));
    let cfg = config(&root, task, algo, sampler, 3000);
    let straight = root.join("straight");
    finished(
        deer()
            .args(["train", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&straight)
            .output()
            .unwrap(),
    );
    let reference = episodes(&only_run_dir(&straight));
    assert!(reference.lines().count() >= 3, "{reference}");

    let stopped = root.join("stopped");
    let (dir, out) = start_and_stop(&cfg, &stopped, signal);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    if signal == libc::SIGINT {
        assert_eq!(out.status.code(), Some(130), "{err}");
        assert!(err.contains("--resume"), "{err}");
    } else {
        assert!(!out.status.success());
    }
    let partial = episodes(&dir);
    let detector_before = std::fs::read_to_string(dir.join("detector.csv")).ok();
    assert!(
        partial.len() < reference.len(),
        "{task} {algo} {sampler}: the run was not stopped early"
    );
    let resumed = finished(deer().args(["train", "--resume"]).arg(&dir).output().unwrap());
    let summary: serde_json::Value = serde_json::from_slice(&resumed.stdout).unwrap();
    assert_eq!(summary["env_steps"], 3000);
    if signal == libc::SIGINT {
        let first: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        table2_counts_every_segment(&root, &first, &summary, &dir);
    }
    assert_eq!(
        episodes(&dir),
        reference,
        "{task} {algo} {sampler}: resumed episodes differ"
    );
    if sampler.starts_with("deer") {
        let straight_dir = only_run_dir(&straight);
        let want = std::fs::read_to_string(straight_dir.join("detector.csv")).unwrap();
        assert!(
            want.lines().filter(|l| l.contains(",1,")).count() >= 1,
            "no detection: {want}"
        );
        assert!(detector_before.is_some_and(|d| d.len() < want.len()));
        assert_eq!(std::fs::read_to_string(dir.join("detector.csv")).unwrap(), want);
    }
    // the TensorBoard file was cut back too: one episodic_return point per episode, none repeated
    let tb = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.to_str().unwrap().contains("tfevents"))
        .unwrap();
    let points = count_occurrences(&std::fs::read(tb).unwrap(), b"charts/episodic_return");
    assert_eq!(points, reference.lines().count() - 1);
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn ctrl_c_then_resume_matches_sac_per_hopper() {
    interrupted_equals_uninterrupted("hopper-v4", "sac", "per", libc::SIGINT);
}

#[test]
fn ctrl_c_then_resume_matches_td3_la3p_ant() {
    interrupted_equals_uninterrupted("ant-v4", "td3", "la3p", libc::SIGINT);
}

#[test]
fn kill_then_resume_from_periodic_checkpoint_matches_sac_cer_pendulum() {
    interrupted_equals_uninterrupted("inverted-double-pendulum-v4", "sac", "cer", libc::SIGKILL);
}

#[test]
fn kill_then_resume_matches_td3_uniform_half_cheetah() {
    interrupted_equals_uninterrupted("half-cheetah-v4", "td3", "uniform", libc::SIGKILL);
}

#[test]
fn ctrl_c_then_resume_matches_sac_deer_hopper() {
    interrupted_equals_uninterrupted("hopper-v4", "sac", "deer", libc::SIGINT);
}

#[test]
fn kill_then_resume_matches_td3_deer_doe_only_hopper_with_cached_doe() {
    interrupted_equals_uninterrupted("hopper-v4", "td3", "deer-doe-only", libc::SIGKILL);
}

#[test]
fn bad_resume_requests_are_refused_before_training() {
    let root = tmp("bad");
    let stderr = |o: Output| {
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let e = stderr(
        deer()
            .args(["train", "--resume"])
            .arg(root.join("nope"))
            .output()
            .unwrap(),
    );
    assert!(e.contains("no such run directory"), "{e}");
    let e = stderr(deer().args(["train", "--resume"]).arg(&root).output().unwrap());
    assert!(e.contains("no checkpoint.bin"), "{e}");

    // a finished run: changing the agent on resume is refused; a corrupt checkpoint is named
    let cfg = config(&root, "hopper-v4", "sac", "uniform", 400);
    let out = root.join("runs");
    finished(
        deer()
            .args(["train", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap(),
    );
    let dir = only_run_dir(&out);
    let e = stderr(
        deer()
            .args(["train", "--resume"])
            .arg(&dir)
            .args(["--set", "agent.gamma=0.9"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("total_steps and train."), "{e}");
    // extending a finished run is allowed, with other train.* settings too
    let more = finished(
        deer()
            .args(["train", "--resume"])
            .arg(&dir)
            .args(["--set", "total_steps=600", "--set", "train.checkpoint_every=0"])
            .output()
            .unwrap(),
    );
    let s: serde_json::Value = serde_json::from_slice(&more.stdout).unwrap();
    assert_eq!(s["env_steps"], 600);
    // a directory without its run id (from before runs had ids) is refused, naming the file
    let id = dir.join("run_id");
    let kept = std::fs::read(&id).unwrap();
    std::fs::remove_file(&id).unwrap();
    let e = stderr(deer().args(["train", "--resume"]).arg(&dir).output().unwrap());
    assert!(e.contains("no run_id file"), "{e}");
    std::fs::write(&id, kept).unwrap();
    // a truncated checkpoint: the previous one kept beside it is used, with a warning; with both
    // cut short, the resume is refused
    let ck = dir.join("checkpoint.bin");
    let raw = std::fs::read(&ck).unwrap();
    std::fs::write(&ck, &raw[..raw.len() / 2]).unwrap();
    let o = deer().args(["train", "--resume"]).arg(&dir).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success() && e.contains("truncated") && e.contains("using the previous checkpoint"),
        "{e}"
    );
    for p in [dir.join("checkpoint.bin"), dir.join("checkpoint.bin.prev")] {
        let raw = std::fs::read(&p).unwrap();
        std::fs::write(&p, &raw[..raw.len() / 2]).unwrap();
    }
    let e = stderr(deer().args(["train", "--resume"]).arg(&dir).output().unwrap());
    assert!(e.contains("truncated") || e.contains("corrupt"), "{e}");
    let e = stderr(
        deer()
            .args(["train", "--resume"])
            .arg(&dir)
            .args(["--config"])
            .arg(&cfg)
            .output()
            .unwrap(),
    );
    assert!(e.contains("cannot be used with"), "{e}");
    std::fs::remove_dir_all(&root).unwrap();
}

/// The mechanism control samples by DEER's boundary, which its checkpoint section keeps: a resumed
/// run draws as the uninterrupted one did.
#[test]
fn kill_then_resume_matches_sac_deer_flat_hopper() {
    interrupted_equals_uninterrupted("hopper-v4", "sac", "deer-flat", libc::SIGKILL);
}
