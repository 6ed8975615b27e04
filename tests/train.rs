//! `deer train` end to end: a smoke run of a few hundred steps for every task x algorithm x sampler
//! (DEER's four included),
//! the run directory's files, and bad configs refused before any training.

use std::path::PathBuf;

use deer::config::Config;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("deer-train-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn quick(task: &str, algo: &str, sampler: &str) -> Config {
    let text = format!(
        "seed = 1\ntotal_steps = 300\n[env]\ntask = \"{task}\"\nnum_envs = 2\n[[env.changes]]\nat_step = 150\nfriction_scale = 1.5\ndamping_scale = 1.5\n\
         [agent]\nalgo = \"{algo}\"\nhidden = [16, 16]\nbatch_size = 16\n[replay]\ncapacity = 1000\nsampler = \"{sampler}\"\n\
         [train]\nlearning_starts = 100\ndevice = \"cpu\"\nlog_every = 50\neval_every = 200\neval_episodes = 1\n"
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
            for sampler in [
                "uniform",
                "per",
                "cer",
                "la3p",
                "deer",
                "deer-no-dw",
                "deer-td-only",
                "deer-doe-only",
            ] {
                let cfg = quick(task, algo, sampler);
                let s = deer::train::run::train(&cfg, &out)
                    .map(|o| o.summary)
                    .unwrap_or_else(|e| panic!("{task} {algo} {sampler}: {e:#}"));
                assert_eq!(s.env_steps, 300, "{task} {algo} {sampler}");
                // 200 learning steps x replay ratio 1
                assert_eq!(s.grad_steps, 200, "{task} {algo} {sampler}");
                let dir = PathBuf::from(&s.run_dir);
                let name = dir.file_name().unwrap().to_str().unwrap().to_string();
                assert!(
                    name.starts_with(&format!("{task}__{algo}__{sampler}__s1__")),
                    "{name}"
                );
                let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
                let rows: Vec<&str> = metrics.lines().collect();
                assert!(rows[0].starts_with("global_step,critic_loss,actor_loss,alpha,mean_q"));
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
    let s = deer::train::run::train(&cfg, &out).unwrap().summary;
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
    // losses/qf_loss: the metrics.csv critic losses from the first row that has one
    let m = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let losses: Vec<(u64, f32)> = m
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            f[1].parse::<f32>().ok().map(|x| (f[0].parse().unwrap(), x))
        })
        .collect();
    let qf = tb["losses/qf_loss"].as_array().unwrap();
    assert_eq!(qf.len(), losses.len());
    for (p, (step, l)) in qf.iter().zip(&losses) {
        assert_eq!(p[0].as_u64().unwrap(), *step);
        assert_eq!(p[1].as_f64().unwrap() as f32, *l);
    }
    for tag in [
        "charts/SPS",
        "losses/actor_loss",
        "losses/alpha",
        "losses/qf1_values",
        "eval/mean_return",
    ] {
        assert!(
            tb[tag].as_array().is_some_and(|a| !a.is_empty()),
            "{tag} missing: {tb}"
        );
    }
}
