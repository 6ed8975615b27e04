//! The `deer` binary as a user runs it: listings, the collect job, and clear errors on bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;
use common::{run as deer, tmp};

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn tasks_lists_all_four_with_dims() {
    let o = deer(&["tasks"]);
    assert!(o.status.success());
    let s = String::from_utf8_lossy(&o.stdout);
    for (name, obs, act) in [
        ("ant-v4", 27, 8),
        ("half-cheetah-v4", 17, 6),
        ("hopper-v4", 11, 3),
        ("inverted-double-pendulum-v4", 11, 1),
    ] {
        let line = s
            .lines()
            .find(|l| l.starts_with(name))
            .unwrap_or_else(|| panic!("{name} missing: {s}"));
        let cols: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(
            (cols[2], cols[3]),
            (obs.to_string().as_str(), act.to_string().as_str()),
            "{line}"
        );
    }
}

#[test]
fn unknown_task_lists_the_valid_ones() {
    let d = tmp("task");
    std::fs::write(d.join("a.csv"), "0\n").unwrap();
    let o = deer(&[
        "rollout",
        "--task",
        "hoper-v4",
        "--actions",
        d.join("a.csv").to_str().unwrap(),
        "--out",
        "x.csv",
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("hoper-v4") && e.contains("hopper-v4") && e.contains("ant-v4"),
        "{e}"
    );
}

#[test]
fn bad_action_files_name_the_line() {
    let d = tmp("actions");
    let out = d.join("o.csv");
    let run = |text: &str| {
        std::fs::write(d.join("a.csv"), text).unwrap();
        deer(&[
            "rollout",
            "--task",
            "hopper-v4",
            "--actions",
            d.join("a.csv").to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let o = run("0,0,0\n0,0\n");
    assert!(
        !o.status.success() && stderr(&o).contains("line 2") && stderr(&o).contains("expected 3"),
        "{}",
        stderr(&o)
    );
    let o = run("0,0,0\n0,nan,0\n");
    assert!(
        !o.status.success() && stderr(&o).contains("line 2") && stderr(&o).contains("not a finite"),
        "{}",
        stderr(&o)
    );
    let o = run("0,0,0\n0,1e400,0\n");
    assert!(
        !o.status.success() && stderr(&o).contains("line 2"),
        "{}",
        stderr(&o)
    );
    assert!(!stderr(&o).contains("panicked"));
    let o = run("0.1,0.2,0.3\n");
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(text.starts_with("step,reward,terminated,truncated,obs_0,"));
    assert_eq!(text.lines().count(), 2);
    // an initial state of the wrong size
    std::fs::write(d.join("s.csv"), "1,2,3\n").unwrap();
    let o = deer(&[
        "rollout",
        "--task",
        "hopper-v4",
        "--actions",
        d.join("a.csv").to_str().unwrap(),
        "--init-state",
        d.join("s.csv").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("expected qpos (6) then qvel (6)"),
        "{}",
        stderr(&o)
    );
}

fn write_config(dir: &Path, body: &str) -> PathBuf {
    let p = dir.join("c.toml");
    std::fs::write(&p, body).unwrap();
    p
}

#[test]
fn bad_configs_name_the_field_and_choices() {
    let d = tmp("config");
    let p = write_config(
        &d,
        "total_steps = 100\n[env]\ntask = \"hopper-v4\"\nnum_env = 2\n",
    );
    let o = deer(&["collect", "--config", p.to_str().unwrap()]);
    let e = stderr(&o);
    assert!(
        !o.status.success() && e.contains("num_env") && e.contains("num_envs"),
        "{e}"
    );
    let p = write_config(&d, "total_steps = 100\n[env]\ntask = \"walker-v4\"\n");
    let e = stderr(&deer(&["collect", "--config", p.to_str().unwrap()]));
    assert!(e.contains("walker-v4") && e.contains("half-cheetah-v4"), "{e}");
    let p = write_config(
        &d,
        "total_steps = 100\n[env]\ntask = \"hopper-v4\"\n[[env.changes]]\nat_step = 50\nfriction_scale = -1.0\n",
    );
    let e = stderr(&deer(&["collect", "--config", p.to_str().unwrap()]));
    assert!(e.contains("env.changes[0]") && e.contains("friction"), "{e}");
}

#[test]
fn collect_logs_episodes_with_their_phase() {
    let d = tmp("collect");
    let p = write_config(
        &d,
        "seed = 1\ntotal_steps = 4000\n[env]\ntask = \"hopper-v4\"\nnum_envs = 4\n[[env.changes]]\nat_step = 2000\nfriction_scale = 1.5\ndamping_scale = 2.0\n",
    );
    let o = deer(&[
        "collect",
        "--config",
        p.to_str().unwrap(),
        "--out",
        d.join("runs").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value = {
        let s = String::from_utf8_lossy(&o.stdout);
        serde_json::from_str(&s[s.find('{').unwrap()..]).unwrap()
    };
    assert_eq!(summary["env_steps"], 4000);
    let run = PathBuf::from(summary["run_dir"].as_str().unwrap());
    assert!(
        run.file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .starts_with("hopper-v4__random__s1__")
    );
    let eps = std::fs::read_to_string(run.join("episodes.csv")).unwrap();
    let rows: Vec<Vec<f64>> = eps
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    assert!(rows.len() > 20);
    // every episode that ended by step 2000 ran under phase 0
    assert!(rows.iter().filter(|r| r[0] <= 2000.0).all(|r| r[4] == 0.0));
    assert!(
        rows.iter().any(|r| r[4] == 1.0),
        "some episodes must run under the changed physics"
    );
    let cfg = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(cfg.contains("friction_scale = 1.5"));
}

/// `deer config show` prints every key of the resolved config with a note, as TOML that reads back
/// as the same config; no key goes without a note.
#[test]
fn config_show_documents_every_key() {
    let all = [
        "replay.sampler=\"deer\"",
        "agent.target_entropy=-3.0",
        "env.changes=[{at_step = 10, damping_scale = 2.0}]",
    ];
    let cfg = deer::config::Config::parse(
        "total_steps = 100\n[env]\ntask = \"ant-v4\"\n",
        &all.map(String::from),
    )
    .unwrap();
    assert_eq!(deer::config_docs::undocumented(&cfg), Vec::<String>::new());
    let mut args = vec!["config", "show", "--config", "configs/quick/hopper-deer.toml"];
    for a in &all {
        args.extend(["--set", a]);
    }
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_deer"))
        .args(&args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(
        text.contains("window = 250  # window size m of Eqs. 12-14"),
        "{text}"
    );
    let back = deer::config::Config::parse(&text, &[]).unwrap();
    let want = deer::config::Config::load(
        std::path::Path::new("configs/quick/hopper-deer.toml"),
        &all.map(String::from),
    )
    .unwrap();
    assert_eq!(back, want);
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_deer"))
        .args(["config", "show", "--set", "replay.nope=1"])
        .output()
        .unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("nope"));
}

/// The README's main job at a small size: a trunk, then PER and DEER branches from its checkpoint
/// through the same change; what it prints and writes, and that both branches share the trunk's
/// history.
#[test]
fn demo_branches_per_and_deer_through_one_change() {
    // three branches: PER, DEER at the paper's reading, DEER at the study's setting (the preset)
    let dir = tmp("demo");
    let cfg = write_config(
        &dir,
        "seed = 1\ntotal_steps = 1500\n[env]\ntask = \"inverted-double-pendulum-v4\"\napply = \"immediate\"\n\
         [agent]\nhidden = [32, 32]\nbatch_size = 64\n[replay]\ncapacity = 4000\n\
         [replay.deer.detector]\nwindow = 200\n\
         [train]\nlearning_starts = 500\nlog_every = 500\neval_every = 0\ncheckpoint_every = 0\nlog_rewards = true\n",
    );
    let out = dir.join("out");
    let (c, o) = (cfg.to_str().unwrap(), out.to_str().unwrap());
    let r = deer(&[
        "demo",
        "--config",
        c,
        "--change",
        "damping=15",
        "--steps-after",
        "700",
        "--out",
        o,
    ]);
    assert!(r.status.success(), "{}", stderr(&r));
    let text = String::from_utf8_lossy(&r.stdout);
    for want in [
        "physics change: friction x1 damping x15 at step 1500",
        "DEER declared change points:",
        "DEER - PER",
        "deer-study",
        // the held-out answers beside the one seed, from the committed tables
        "the study's setting, 10 held-out seeds: -296 [-1200, +706], DEER better in 3 of 10",
        "the paper's reading, 10 seeds: -2942 [-4288, -1686], DEER better in 0 of 10",
        "HalfCheetah SAC, the best cell: the study's setting, 10 held-out seeds: +280 [+184, +370], DEER better in 9 of 10",
        // stage 4: DEER against the recency samplers that need no detector
        "against ERE recency (no detector), 10 held-out seeds: -670 [-800, -548], DEER better in 0 of 10",
        "against Truncated Geometric recency, 10 held-out seeds: -260 [-357, -149], DEER better in 1 of 10",
        "Hopper SAC, DEER told the true change against Truncated Geometric recency, 10 held-out seeds: -36 [-133, +59], DEER better in 4 of 10",
    ] {
        assert!(text.contains(want), "{want:?} missing from\n{text}");
    }
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("demo.json")).unwrap()).unwrap();
    assert_eq!(j["change_step"], 1500);
    assert_eq!(
        (
            j["per"]["sampler"].as_str(),
            j["deer"]["sampler"].as_str(),
            j["deer_study"]["sampler"].as_str()
        ),
        (Some("per"), Some("deer"), Some("deer"))
    );
    assert!(j["per"]["change_points"].is_null() && j["deer"]["change_points"].is_array());
    // the study's branch runs at the preset's importance-sampling setting, the other at the paper's
    let cfg_of = |k: &str| {
        let dir = Path::new(j[k]["run_dir"].as_str().unwrap());
        deer::config::Config::load(&dir.join("config.toml"), &[]).unwrap()
    };
    let (paper, study) = (
        cfg_of("deer").replay.per.clone(),
        cfg_of("deer_study").replay.per.clone(),
    );
    assert_eq!((paper.alpha, paper.beta_start, paper.beta_end), (0.6, 0.4, 1.0));
    assert_eq!((study.alpha, study.beta_start, study.beta_end), (0.4, 0.4, 0.4));
    let ds = j["deer_study"]["after"].as_f64().unwrap() - j["per"]["after"].as_f64().unwrap();
    assert!((j["deer_study_minus_per"].as_f64().unwrap() - ds).abs() < 1e-9);
    let (p, d) = (
        j["per"]["after"].as_f64().unwrap(),
        j["deer"]["after"].as_f64().unwrap(),
    );
    assert!((j["deer_minus_per"].as_f64().unwrap() - (d - p)).abs() < 1e-9);
    // both branches share the trunk, so the return before the change is one number
    assert_eq!(j["per"]["before"], j["deer"]["before"]);
    // the side-by-side clip: three panels of 160 px, 100 frames (200 steps, every 2nd), the
    // panels differing (the trunk under the old physics, the branches under the new); or, with no
    // EGL context, the reason and no file (unless CI requires the renderer)
    match (j["clip"].get("Ok"), j["clip"].get("Err")) {
        (Some(p), _) => {
            assert!(text.contains("side by side"), "{text}");
            let (w, h, frames) = deer::video::read_frames(Path::new(p.as_str().unwrap())).unwrap();
            assert_eq!((w, h, frames.len()), (640, 160, 100));
            // panel k of every frame, below its 22-pixel label band
            let panel = |k: usize| -> Vec<u8> {
                let rows = |f: &Vec<u8>| -> Vec<u8> {
                    (22..h)
                        .flat_map(|y| f[(y * w + k * 160) * 3..(y * w + (k + 1) * 160) * 3].to_vec())
                        .collect()
                };
                frames.iter().flat_map(rows).collect()
            };
            assert!(
                panel(0) != panel(1) && panel(1) != panel(2) && panel(2) != panel(3),
                "two panels show the same pictures"
            );
        }
        (None, Some(e)) => {
            assert!(std::env::var("DEER_REQUIRE_RENDER").is_err(), "no clip: {e}");
            assert!(!out.join("demo.png").exists());
        }
        _ => panic!("demo.json's clip is neither Ok nor Err: {j}"),
    }
    for k in ["per", "deer", "deer_study"] {
        for f in ["early", "final"] {
            assert!(j[k][f].as_f64().is_some_and(f64::is_finite), "{k}.{f}: {j}");
        }
    }
    // both branches start with the trunk's episodes, then differ only after the change
    let eps = |k: &str| {
        std::fs::read_to_string(Path::new(j[k]["run_dir"].as_str().unwrap()).join("episodes.csv")).unwrap()
    };
    let trunk =
        std::fs::read_to_string(Path::new(j["trunk_dir"].as_str().unwrap()).join("episodes.csv")).unwrap();
    assert!(eps("per").starts_with(&trunk) && eps("deer").starts_with(&trunk));
    assert!(
        eps("per")
            .lines()
            .skip(trunk.lines().count())
            .all(|l| l.ends_with(",1")),
        "post-change episodes are phase 1"
    );

    let r = deer(&["demo", "--config", c, "--change", "damping=1e9", "--out", o]);
    assert!(
        !r.status.success() && stderr(&r).contains("--change"),
        "{}",
        stderr(&r)
    );
    let r = deer(&["demo", "--config", c, "--change", "viscosity=2", "--out", o]);
    assert!(
        !r.status.success() && stderr(&r).contains("valid keys: friction, damping"),
        "{}",
        stderr(&r)
    );
    let r = deer(&[
        "demo",
        "--config",
        c,
        "--set",
        "env.changes=[{at_step = 100, damping_scale = 2.0}]",
        "--out",
        o,
    ]);
    assert!(
        !r.status.success() && stderr(&r).contains("no env.changes"),
        "{}",
        stderr(&r)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// docs/config.md lists every key as `deer config show` prints it (scripts/config-doc regenerates it).
#[test]
fn config_reference_page_matches_config_show() {
    let o = deer(&["config", "show", "--set", "replay.sampler=deer"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let shown = String::from_utf8(o.stdout).unwrap();
    let page = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/config.md")).unwrap();
    let listing = page
        .split("```toml\n")
        .last()
        .and_then(|b| b.split("```").next())
        .unwrap();
    assert_eq!(
        listing.trim_end(),
        shown.trim_end(),
        "docs/config.md is out of date: run scripts/config-doc"
    );
}

/// A reader that has gone (`| head -1`) ends deer quietly: no panic, no backtrace. The reader here
/// exits at once and deer writes 0.3 s later, so every write meets a closed pipe.
#[test]
fn a_closed_stdout_is_not_a_panic() {
    let exe = env!("CARGO_BIN_EXE_deer");
    let o = Command::new("sh")
        .arg("-c")
        .arg(format!(
            "{{ sleep 0.3; '{exe}' tasks; '{exe}' config show; }} | true"
        ))
        .output()
        .unwrap();
    let err = stderr(&o);
    assert!(!err.contains("panicked") && !err.contains("Broken pipe"), "{err}");
}

#[test]
fn detect_calibrates_mu_on_a_bootstrapped_null_and_names_bad_flags() {
    let dir = tmp("detect-null");
    let stream = dir.join("r.csv");
    // a deterministic stationary stream (a 64-bit LCG's top bits, centred)
    let mut x: u64 = 1;
    let rows: Vec<String> = (0..4000)
        .map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            format!("{}", (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5)
        })
        .collect();
    std::fs::write(&stream, format!("reward\n{}\n", rows.join("\n"))).unwrap();
    let s = stream.to_str().unwrap();
    let detect = |extra: &[&str]| deer(&[&["detect", "--rewards", s, "--window", "250"], extra].concat());
    let o = detect(&["--null-steps", "20000"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let (mu, null) = (v["threshold"].as_f64().unwrap(), &v["null"]);
    assert_eq!(mu, null["threshold"].as_f64().unwrap(), "{v}");
    assert!(
        mu > null["max"].as_f64().unwrap() && null["max"].as_f64() >= null["q99"].as_f64(),
        "{v}"
    );
    assert_eq!(
        (null["steps"].as_u64(), null["block"].as_u64()),
        (Some(20000), Some(250))
    );
    // an explicit --threshold wins over the calibrated one
    let o = detect(&["--null-steps", "20000", "--threshold", "0.3"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["threshold"].as_f64(), Some(0.3));
    let err = |extra: &[&str]| {
        let o = detect(extra);
        assert!(!o.status.success());
        stderr(&o)
    };
    assert!(err(&["--null-steps", "100"]).contains("--null-steps = 100"));
    assert!(err(&["--null-steps", "20000", "--block", "3000"]).contains("--block = 3000"));
    assert!(
        err(&["--block", "10"]).contains("--null-steps"),
        "--block without --null-steps"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `--preset NAME` applies its overrides before `--set` (so `--set` wins); an unknown name is
/// refused naming the presets.
#[test]
fn a_preset_sets_its_keys_before_set_and_an_unknown_one_is_refused() {
    let dir = tmp("preset");
    let cfg = write_config(
        &dir,
        "seed = 1\ntotal_steps = 300\n[env]\ntask = \"inverted-double-pendulum-v4\"\n\
         [agent]\nhidden = [16, 16]\nbatch_size = 32\n[replay]\ncapacity = 1000\n\
         [train]\nlearning_starts = 100\nlog_every = 100\neval_every = 0\ncheckpoint_every = 0\n",
    );
    let (c, o) = (cfg.to_str().unwrap(), dir.join("runs"));
    let r = deer(&[
        "train",
        "--config",
        c,
        "--preset",
        "deer-study",
        "--set",
        "replay.per.beta_end=0.5",
        "--out",
        o.to_str().unwrap(),
    ]);
    assert!(r.status.success(), "{}", stderr(&r));
    let s: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    let run = Path::new(s["run_dir"].as_str().unwrap());
    let got = deer::config::Config::load(&run.join("config.toml"), &[]).unwrap();
    assert_eq!(got.replay.sampler, deer::replay::SamplerKind::Deer);
    let p = got.replay.per.clone();
    assert_eq!((p.alpha, p.beta_start, p.beta_end), (0.4, 0.4, 0.5));
    let r = deer(&[
        "train",
        "--config",
        c,
        "--preset",
        "deer-best",
        "--out",
        o.to_str().unwrap(),
    ]);
    assert!(
        !r.status.success() && stderr(&r).contains("one of deer-study"),
        "{}",
        stderr(&r)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
