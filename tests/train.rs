//! `deer train` end to end: a smoke run of a few hundred steps for every task x algorithm x sampler
//! (DEER's four included),
//! the run directory's files, and bad configs refused before any training.

use std::path::PathBuf;

mod common;
use common::{deer, tmp};

use deer::config::Config;

fn quick(task: &str, algo: &str, sampler: &str) -> Config {
    // IDP's geoms never touch: a friction change there is refused (it could not act)
    let friction = if task.starts_with("inverted") {
        ""
    } else {
        "friction_scale = 1.5\n"
    };
    // the timing control needs the DEER run it replays (the smoke test sets it)
    let share = match sampler {
        "deer-share" => "[replay.share]\nfrom = \"set by the caller\"\n",
        _ => "",
    };
    let text = format!(
        "seed = 1\ntotal_steps = 300\n[env]\ntask = \"{task}\"\nnum_envs = 2\n[[env.changes]]\nat_step = 150\n{friction}damping_scale = 1.5\n\
         [agent]\nalgo = \"{algo}\"\nhidden = [16, 16]\nbatch_size = 16\n[replay]\ncapacity = 1000\nsampler = \"{sampler}\"\n\
         {share}[train]\nlearning_starts = 100\ndevice = \"cpu\"\nlog_every = 50\neval_every = 200\neval_episodes = 1\n"
    );
    Config::parse(&text, &[]).unwrap()
}

#[test]
fn smoke_every_task_algorithm_and_sampler() {
    let out = tmp("smoke");
    for task in [
        "ant-v4",
        "half-cheetah-v4",
        "hopper-v4",
        "inverted-double-pendulum-v4",
    ] {
        for algo in ["sac", "td3"] {
            // the timing control replays the DEER run of the same task and algorithm (the
            // registry lists DEER first)
            let mut deer_run = None;
            for sampler in deer::replay::SamplerKind::ALL.map(|k| k.name()) {
                let mut cfg = quick(task, algo, sampler);
                if sampler == "deer-share" {
                    let from: &PathBuf = deer_run.as_ref().expect("a DEER run before the timing control");
                    cfg.replay
                        .sections
                        .set(deer::replay::sampler::share::ShareConfig {
                            from: from.display().to_string(),
                        });
                }
                let s = deer::train::start::train(&cfg, &out)
                    .map(|o| o.summary)
                    .unwrap_or_else(|e| panic!("{task} {algo} {sampler}: {e:#}"));
                assert_eq!(s.env_steps, 300, "{task} {algo} {sampler}");
                // 200 learning steps x replay ratio 1
                assert_eq!(s.grad_steps, 200, "{task} {algo} {sampler}");
                let dir = PathBuf::from(&s.run_dir);
                if sampler == "deer" {
                    deer_run = Some(std::path::absolute(&dir).unwrap());
                }
                let name = dir.file_name().unwrap().to_str().unwrap().to_string();
                assert!(
                    name.starts_with(&format!("{task}__{algo}__{sampler}__s1__")),
                    "{name}"
                );
                let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
                let rows: Vec<&str> = metrics.lines().collect();
                assert_eq!(
                    rows[0],
                    <deer::train::rows::MetricsRow as deer::csvio::Row>::header()
                );
                let last: Vec<&str> = rows.last().unwrap().split(',').collect();
                assert!(
                    last[1].parse::<f64>().unwrap().is_finite(),
                    "{task} {algo} {sampler}: {metrics}"
                );
                assert!(
                    std::fs::read_to_string(dir.join("eval.csv"))
                        .unwrap()
                        .lines()
                        .count()
                        == 2
                );
                assert!(
                    std::fs::read_to_string(dir.join("config.toml"))
                        .unwrap()
                        .contains(sampler)
                );
            }
        }
    }
}

#[test]
fn bad_training_configs_are_refused() {
    let base = "total_steps = 1000\n[env]\ntask = \"hopper-v4\"\n";
    let err = |extra: &str| format!("{:#}", Config::parse(&format!("{base}{extra}"), &[]).unwrap_err());
    assert!(err("[agent]\nbatch_size = 0\n").contains("agent.batch_size"));
    assert!(err("[agent]\ngamma = 1.5\n").contains("agent.gamma"));
    assert!(err("[agent]\nactor_lr = -1e-3\n").contains("agent.actor_lr"));
    assert!(err("[agent]\nalgo = \"ppo\"\n").contains("td3"));
    assert!(err("[replay]\nsampler = \"rank\"\n").contains("la3p"));
    assert!(err("[replay]\ncapacity = 1\n").contains("replay.capacity"));
    assert!(err("[replay.deer.detector]\nthreshold = 0.8\n").contains("replay.deer.detector.threshold"));
    assert!(err("[replay.deer.detector]\nsegments = 0\n").contains("replay.deer.detector.segments"));
    assert!(err("[replay.deer.detector]\nwindow = 0\n").contains("replay.deer.detector.window"));
    assert!(
        err("[replay.deer]\npriority_refresh_every = 0\n").contains("replay.deer.priority_refresh_every")
    );
    assert!(err("[replay]\nsampler = \"deer-typo\"\n").contains("deer-doe-only"));
    let e = err("[train]\npriority_backend = \"tpu\"\n");
    assert!(e.contains("tpu") && e.contains("`auto`, `gpu`, `cpu`"), "{e}");
    let e = err("[agent]\nbatchsize = 3\n");
    assert!(e.contains("batchsize") && e.contains("batch_size"), "{e}");
}

/// Every scalar of a run directory, read with TensorBoard's own event reader.
fn tensorboard_scalars(dir: &std::path::Path) -> serde_json::Value {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = std::process::Command::new(root.join(".deps/venv/bin/python"))
        .arg(root.join("tests/reference/tb_scalars.py"))
        .arg(dir)
        .output()
        .expect("run scripts/setup: the venv's python");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn tensorboard_reads_the_same_scalars_as_the_csv_logs() {
    let out = tmp("tb");
    let cfg = quick("hopper-v4", "sac", "uniform");
    let s = deer::train::start::train(&cfg, &out).unwrap().summary;
    let dir = PathBuf::from(&s.run_dir);
    let tb = tensorboard_scalars(&dir);
    // charts/episodic_return: one point per episodes.csv row, same step, same return (as f32)
    let csv = std::fs::read_to_string(dir.join("episodes.csv")).unwrap();
    let rows: Vec<(u64, f64)> = csv
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].parse().unwrap(), f[2].parse().unwrap())
        })
        .collect();
    let ret = tb["charts/episodic_return"].as_array().unwrap();
    assert!(!rows.is_empty());
    assert_eq!(ret.len(), rows.len());
    for (p, (step, r)) in ret.iter().zip(&rows) {
        assert_eq!(p[0].as_u64().unwrap(), *step);
        assert_eq!(p[1].as_f64().unwrap() as f32, *r as f32);
    }
    // CleanRL's loss tags: the metrics.csv columns of the same name, row by row; qf_loss is the mean
    // of the two critics' losses
    let m = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let header: Vec<&str> = m.lines().next().unwrap().split(',').collect();
    let rows: Vec<Vec<&str>> = m.lines().skip(1).map(|l| l.split(',').collect()).collect();
    for tag in [
        "qf1_loss",
        "qf2_loss",
        "qf_loss",
        "qf1_values",
        "qf2_values",
        "actor_loss",
        "alpha",
        "alpha_loss",
    ] {
        let col = header
            .iter()
            .position(|h| *h == tag)
            .unwrap_or_else(|| panic!("{tag} column"));
        let want: Vec<(u64, f32)> = rows
            .iter()
            .filter_map(|r| r[col].parse::<f32>().ok().map(|x| (r[0].parse().unwrap(), x)))
            .collect();
        let got = tb[format!("losses/{tag}")]
            .as_array()
            .unwrap_or_else(|| panic!("losses/{tag} missing: {tb}"));
        assert!(!want.is_empty(), "{tag}");
        assert_eq!(got.len(), want.len(), "{tag}");
        for (p, (step, v)) in got.iter().zip(&want) {
            assert_eq!(p[0].as_u64().unwrap(), *step, "{tag}");
            assert_eq!(p[1].as_f64().unwrap() as f32, *v, "{tag}");
        }
    }
    for r in rows.iter().filter(|r| !r[1].is_empty()) {
        let (a, b, mean): (f32, f32, f32) = (
            r[1].parse().unwrap(),
            r[2].parse().unwrap(),
            r[3].parse().unwrap(),
        );
        assert_eq!(mean, 0.5 * (a + b), "qf_loss is the critics' mean");
    }
    for tag in ["charts/SPS", "charts/episodic_length", "eval/episodic_return"] {
        assert!(
            tb[tag].as_array().is_some_and(|a| !a.is_empty()),
            "{tag} missing: {tb}"
        );
    }
    // the config as CleanRL's hyperparameter table
    let text = tb["hyperparameters"]
        .as_str()
        .unwrap_or_else(|| panic!("no hyperparameters text: {tb}"));
    assert!(
        text.starts_with("|param|value|") && text.contains("|agent.algo|sac|"),
        "{text}"
    );
}

/// A finished run leaves its policy (and the best one by evaluation) for `deer eval`, which runs
/// deterministic episodes under the run's phases or any physics; bad requests are errors.
#[test]
fn eval_runs_the_exported_policies() {
    let out = tmp("eval");
    let cfg = quick("hopper-v4", "td3", "uniform");
    let s = deer::train::start::train(&cfg, &out).unwrap().summary;
    let dir = PathBuf::from(&s.run_dir);
    assert!(dir.join("policy.safetensors").is_file() && dir.join("best_policy.safetensors").is_file());
    let deer = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_deer"))
            .arg("eval")
            .arg(&dir)
            .args(args)
            .output()
            .unwrap()
    };
    for args in [
        vec!["--episodes", "2", "--phase", "1"],
        vec![
            "--episodes",
            "2",
            "--physics",
            "friction=2,damping=0.5",
            "--checkpoint",
            "best",
        ],
    ] {
        let o = deer(&args);
        assert!(
            o.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(j["episodes"], 2);
        assert_eq!(j["per_episode"].as_array().unwrap().len(), 2);
        assert!(j["mean_return"].as_f64().unwrap().is_finite());
    }
    let o = deer(&["--phase", "1", "--episodes", "1"]);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (j["friction_scale"].as_f64(), j["damping_scale"].as_f64()),
        (Some(1.5), Some(1.5))
    );
    // the same seed gives the same episodes (deterministic policy and resets)
    assert_eq!(
        deer(&["--episodes", "2"]).stdout,
        deer(&["--episodes", "2"]).stdout
    );
    for (args, why) in [
        (vec!["--phase", "5"], "phases 0-1"),
        (vec!["--episodes", "0"], "--episodes"),
        (vec!["--physics", "damping=1e9"], "damping scale"),
    ] {
        let o = deer(&args);
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && e.contains(why), "{args:?}: {e}");
    }
}

/// Every start of a run appends its build to `provenance.jsonl`: the commit this checkout is at
/// (from git, independently of the binary), whether the code differed from it, and the build id,
/// the CRC-32 of the executable as Python's zlib computes it; a resume adds a line, a branch starts
/// its own file.
#[test]
fn every_run_records_the_build_that_made_it() {
    use std::process::Command;
    let dir = tmp("provenance");
    let path = dir.join("c.toml");
    std::fs::write(
        &path,
        quick("inverted-double-pendulum-v4", "sac", "uniform").to_toml(),
    )
    .unwrap();
    let s = common::train(&path, &dir.join("runs"), &[]);
    let run = PathBuf::from(s["run_dir"].as_str().unwrap());
    let bin = env!("CARGO_BIN_EXE_deer");
    let resumed = common::run(&[
        "train",
        "--resume",
        run.to_str().unwrap(),
        "--set",
        "total_steps=400",
    ]);
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    let branch = common::run(&[
        "train",
        "--branch",
        run.to_str().unwrap(),
        "--set",
        "total_steps=500",
        "--out",
        dir.join("b").to_str().unwrap(),
    ]);
    assert!(
        branch.status.success(),
        "{}",
        String::from_utf8_lossy(&branch.stderr)
    );
    let b: serde_json::Value = serde_json::from_slice(&branch.stdout).unwrap();
    let lines = |d: &std::path::Path| -> Vec<serde_json::Value> {
        std::fs::read_to_string(d.join("provenance.jsonl"))
            .unwrap_or_else(|e| panic!("{}: {e}", d.display()))
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let (segs, bsegs) = (
        lines(&run),
        lines(std::path::Path::new(b["run_dir"].as_str().unwrap())),
    );
    let starts: Vec<(&str, u64)> = segs
        .iter()
        .map(|s| (s["start"].as_str().unwrap(), s["at_step"].as_u64().unwrap()))
        .collect();
    assert_eq!(starts, vec![("fresh", 0), ("resume", 300)], "{segs:?}");
    assert_eq!(
        (
            bsegs.len(),
            bsegs[0]["start"].as_str(),
            bsegs[0]["at_step"].as_u64()
        ),
        (1, Some("branch"), Some(400))
    );
    let git = |args: &[&str]| -> Option<String> {
        let o = Command::new("git")
            .arg("-C")
            .arg(env!("CARGO_MANIFEST_DIR"))
            .args(args)
            .output()
            .ok()?;
        o.status
            .success()
            .then(|| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let want_id = Command::new("python3")
        .args(["-c", "import sys, zlib; d = open(sys.argv[1], 'rb').read(); print('crc32:%08x:%d' % (zlib.crc32(d), len(d)))", bin])
        .output()
        .unwrap();
    let want_id = String::from_utf8_lossy(&want_id.stdout).trim().to_string();
    for seg in segs.iter().chain(&bsegs) {
        assert_eq!(seg["build_id"].as_str(), Some(want_id.as_str()), "{seg}");
        assert_eq!(
            seg["format"].as_u64(),
            Some(deer::run_dir::FORMAT as u64),
            "{seg}"
        );
        match git(&["rev-parse", "HEAD"]) {
            Some(head) => {
                assert_eq!(seg["commit"].as_str(), Some(head.as_str()), "{seg}");
                let code = deer::provenance::CODE_PATHS.split(' ');
                let mut args = vec!["status", "--porcelain", "--untracked-files=all", "--"];
                args.extend(code);
                let dirty = !git(&args).unwrap().is_empty();
                assert_eq!(seg["dirty"].as_bool(), Some(dirty), "{seg}");
            }
            None => assert_eq!(seg["commit"].as_str(), Some("unknown"), "{seg}"),
        }
    }
    // a run directory a newer deer wrote is refused by the report, naming the format
    let mut newer = segs[0].clone();
    newer["format"] = serde_json::json!(deer::run_dir::FORMAT + 1);
    let text = std::fs::read_to_string(run.join("provenance.jsonl")).unwrap();
    std::fs::write(run.join("provenance.jsonl"), format!("{text}{newer}\n")).unwrap();
    let e = deer::provenance::read(&run).unwrap_err().to_string();
    assert!(
        e.contains("newer deer") && e.contains(&format!("format {}", deer::run_dir::FORMAT + 1)),
        "{e}"
    );
    // ... by the report and by a resume, before any of its other files is read: a newer layout's
    // episodes.csv (a renamed column) must not be what the refusal names
    let eps = std::fs::read_to_string(run.join("episodes.csv")).unwrap();
    std::fs::write(
        run.join("episodes.csv"),
        eps.replacen("return", "episode_return", 1),
    )
    .unwrap();
    let rep = deer()
        .args(["report"])
        .arg(&run)
        .arg("--out")
        .arg(dir.join("rep"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&rep.stderr);
    assert!(e.contains("newer deer") && !e.contains("episode_return"), "{e}");
    let res = deer()
        .args(["train", "--resume"])
        .arg(&run)
        .args(["--set", "total_steps=900"])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success() && e.contains("newer deer"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
