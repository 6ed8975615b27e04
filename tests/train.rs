//! `deer train` end to end: a smoke run of a few hundred steps for every task x algorithm x sampler,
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
            for sampler in ["uniform", "per", "cer", "la3p"] {
                let cfg = quick(task, algo, sampler);
                let s = deer::train::run::train(&cfg, &out)
                    .map(|o| o.summary)
                    .unwrap_or_else(|e| panic!("{task} {algo} {sampler}: {e:#}"));
                assert_eq!(s["env_steps"], 300, "{task} {algo} {sampler}");
                // 200 learning steps x replay ratio 1
                assert_eq!(s["grad_steps"], 200, "{task} {algo} {sampler}");
                let dir = PathBuf::from(s["run_dir"].as_str().unwrap());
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
    let e = err("[agent]\nbatchsize = 3\n");
    assert!(e.contains("batchsize") && e.contains("batch_size"), "{e}");
}
