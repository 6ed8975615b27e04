//! Fault injection: impossible sizes, corrupt checkpoints, a second writer, a killed sweep, diverging
//! training, out-of-range physics, bad rollout input, damaged logs under `deer report`, a failing
//! disk, signals. Each case must end in a clear error (non-zero exit, no backtrace, no partial file)
//! or a warning where the run is still meaningful; plus a randomised kill -9 / resume loop and a
//! randomised byte-flip loop on checkpoints.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use deer::rng::Rng;

fn deer() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_deer"));
    c.env_remove("RUST_BACKTRACE");
    c
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("deer-faults-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A small, fast Hopper run: 1200 steps, checkpoints every 300.
fn config(dir: &Path, extra: &str) -> PathBuf {
    let text = format!(
        "seed = 3\ntotal_steps = 1200\n[env]\ntask = \"hopper-v4\"\nnum_envs = 2\n\
         [agent]\nhidden = [16, 16]\nbatch_size = 16\n[replay]\ncapacity = 2000\nsampler = \"per\"\n\
         [train]\nlearning_starts = 200\ndevice = \"cpu\"\nlog_every = 100\ncheckpoint_every = 300\n{extra}"
    );
    let p = dir.join("c.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// stderr of a command that must fail: non-zero status, no panic or backtrace.
fn fails(o: Output) -> String {
    let e = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(!o.status.success(), "expected a failure, got success: {e}");
    assert!(
        !e.contains("panicked") && !e.contains("stack backtrace") && !e.contains("RUST_BACKTRACE"),
        "a panic instead of an error: {e}"
    );
    e
}

fn ok(o: Output) -> Output {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    o
}

fn train(cfg: &Path, out: &Path, set: &[&str]) -> Output {
    let mut c = deer();
    c.args(["train", "--config"]).arg(cfg).arg("--out").arg(out);
    for s in set {
        c.args(["--set", s]);
    }
    c.output().unwrap()
}

fn only_run(out: &Path) -> PathBuf {
    let v: Vec<PathBuf> = std::fs::read_dir(out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    assert_eq!(v.len(), 1, "{v:?}");
    v[0].clone()
}

#[test]
fn impossible_sizes_are_refused_before_anything_is_allocated() {
    let d = tmp("sizes");
    let cfg = config(&d, "");
    let out = d.join("runs");
    for (set, what) in [
        (
            vec!["replay.capacity=1000000000000"],
            "replay buffer (replay.capacity)",
        ),
        (vec!["agent.hidden=[100000, 100000]"], "networks (agent.hidden)"),
        (
            vec!["env.num_envs=300000", "replay.capacity=300000"],
            "env copies (env.num_envs)",
        ),
    ] {
        let e = fails(train(&cfg, &out, &set));
        assert!(
            e.contains(what) && e.contains("is available on this machine"),
            "{set:?}: {e}"
        );
    }
    assert!(!out.exists(), "a run directory was left behind");
    let e = fails(
        deer()
            .args(["bench", "replay", "--capacity", "1000000000000"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("is available on this machine"), "{e}");
}

/// Train to the end with checkpoints, then flip one byte of the checkpoint: the resume must refuse it
/// by name and fall back to the previous checkpoint; with both damaged it must refuse.
#[test]
fn corrupt_checkpoints_are_refused_and_the_previous_one_is_used() {
    let d = tmp("flip");
    let cfg = config(&d, "");
    let out = d.join("runs");
    ok(train(&cfg, &out, &["total_steps=900"]));
    let run = only_run(&out);
    let main = run.join("checkpoint.bin");
    let prev = run.join("checkpoint.bin.prev");
    assert!(main.is_file() && prev.is_file());
    let flip = |p: &Path, at: usize| {
        let mut b = std::fs::read(p).unwrap();
        let at = at % b.len();
        b[at] ^= 0x10;
        std::fs::write(p, b).unwrap();
    };
    flip(&main, 5000);
    let o = ok(deer()
        .args(["train", "--resume"])
        .arg(&run)
        .args(["--set", "total_steps=1200"])
        .output()
        .unwrap());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("is corrupt")
            && e.contains("checkpoint.bin")
            && e.contains("using the previous checkpoint"),
        "{e}"
    );
    // both damaged: refused, naming the files
    flip(&main, 77);
    flip(&prev, 12345);
    let e = fails(
        deer()
            .args(["train", "--resume"])
            .arg(&run)
            .args(["--set", "total_steps=1500"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("checkpoint.bin") && e.contains("not usable"), "{e}");
}

/// Every single-byte change anywhere in a checkpoint is detected (header, lengths, names, payloads,
/// checksums, trailer): 40 random positions, each on a fresh copy.
#[test]
fn random_byte_flips_are_all_detected() {
    let d = tmp("flips");
    let cfg = config(&d, "");
    let out = d.join("runs");
    ok(train(&cfg, &out, &["total_steps=400"]));
    let run = only_run(&out);
    let good = std::fs::read(run.join("checkpoint.bin")).unwrap();
    assert!(deer::checkpoint::Reader::open(&run.join("checkpoint.bin")).is_ok());
    let mut rng = Rng::new(9, 9);
    let path = d.join("flipped.bin");
    for k in 0..40 {
        let mut b = good.clone();
        let at = rng.below(b.len() as u64) as usize;
        b[at] ^= 1 << rng.below(8);
        std::fs::write(&path, &b).unwrap();
        let r = deer::checkpoint::Reader::open(&path);
        assert!(r.is_err(), "flip {k} at byte {at} of {} went unnoticed", b.len());
    }
}

#[test]
fn a_second_writer_is_refused_naming_the_first() {
    let d = tmp("lock");
    let cfg = config(&d, "");
    let out = d.join("runs");
    ok(train(&cfg, &out, &["total_steps=400"]));
    let run = only_run(&out);
    let mut first = deer()
        .args(["train", "--resume"])
        .arg(&run)
        .args(["--set", "total_steps=200000", "--set", "train.checkpoint_every=0"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // wait until it holds the lock (its PID in .lock)
    let t = Instant::now();
    while std::fs::read_to_string(run.join(".lock")).map_or(true, |s| s.trim() != first.id().to_string()) {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the first writer never took the lock"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let e = fails(
        deer()
            .args(["train", "--resume"])
            .arg(&run)
            .args(["--set", "total_steps=3000"])
            .output()
            .unwrap(),
    );
    assert!(
        e.contains("in use by another deer process") && e.contains(&first.id().to_string()),
        "{e}"
    );
    // kill -9 the holder: its lock is gone with it, and a new writer takes over
    first.kill().unwrap();
    first.wait().unwrap();
    ok(deer()
        .args(["train", "--resume"])
        .arg(&run)
        .args(["--set", "total_steps=600"])
        .output()
        .unwrap());
}

#[test]
fn diverging_training_says_no_checkpoint_exists() {
    let d = tmp("diverge");
    let cfg = config(&d, "");
    let e = fails(train(
        &cfg,
        &d.join("runs"),
        &[
            "agent.critic_lr=1e6",
            "agent.actor_lr=1e6",
            "train.checkpoint_every=100000",
        ],
    ));
    assert!(
        e.contains("not finite") && e.contains("before the first checkpoint"),
        "{e}"
    );
    assert!(!e.contains("Some("), "{e}");
}

#[test]
fn physics_scales_outside_the_stable_range_are_refused() {
    let d = tmp("physics");
    let cfg = config(&d, "[[env.changes]]\nat_step = 600\ndamping_scale = 1e30\n");
    let e = fails(train(&cfg, &d.join("runs"), &[]));
    assert!(e.contains("env.changes[0]") && e.contains("damping scale"), "{e}");
    let acts = d.join("a.csv");
    std::fs::write(&acts, "0.1,0.2,0.3\n").unwrap();
    for phys in ["friction=1e30", "damping=1e30,friction=1"] {
        let e = fails(
            deer()
                .args(["rollout", "--task", "hopper-v4", "--actions"])
                .arg(&acts)
                .args(["--physics", phys, "--out"])
                .arg(d.join("o.csv"))
                .output()
                .unwrap(),
        );
        assert!(e.contains("--physics") && e.contains("scale"), "{e}");
    }
}

#[test]
fn bad_rollout_input_is_an_error_and_leaves_no_file() {
    let d = tmp("rollout");
    let rollout = |acts: &str, init: Option<&str>, out: &Path| {
        let a = d.join("a.csv");
        std::fs::write(&a, acts).unwrap();
        let mut c = deer();
        c.args(["rollout", "--task", "hopper-v4", "--actions"])
            .arg(&a)
            .arg("--out")
            .arg(out);
        if let Some(s) = init {
            let p = d.join("init.csv");
            std::fs::write(&p, s).unwrap();
            c.arg("--init-state").arg(p);
        }
        c.output().unwrap()
    };
    let out = d.join("o.csv");
    for acts in ["a,b,c\n", ""] {
        let e = fails(rollout(acts, None, &out));
        assert!(e.contains("no action rows"), "{acts:?}: {e}");
    }
    let e = fails(rollout("1e300,0,0\n", None, &out));
    assert!(e.contains("reward"), "{e}");
    let big = "0,1.25,0,0,0,2e10,0,0,0,0,0,0\n";
    let e = fails(rollout("0,0,0\n", Some(big), &out));
    assert!(e.contains("beyond MuJoCo's limit"), "{e}");
    assert!(!out.exists());
    // --out a directory: refused, and nothing left beside it
    let dir_out = d.join("somedir");
    std::fs::create_dir_all(&dir_out).unwrap();
    let e = fails(rollout("0,0,0\n", None, &dir_out));
    assert!(e.contains("is a directory"), "{e}");
    let stray: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(stray.is_empty(), "{stray:?}");
}

#[test]
fn damaged_logs_are_skipped_by_report_and_the_intact_copy_is_kept() {
    let d = tmp("report");
    let cfg = config(&d, "");
    let out = d.join("runs");
    ok(train(&cfg, &out, &["replay.sampler=\"uniform\""]));
    let run = only_run(&out);
    // three copies of the one run: intact, episodes.csv cut at a line end, a NaN return
    let copy = |name: &str| {
        let to = d.join("copies").join(name);
        std::fs::create_dir_all(&to).unwrap();
        for e in std::fs::read_dir(&run).unwrap() {
            let p = e.unwrap().path();
            if p.is_file() {
                std::fs::copy(&p, to.join(p.file_name().unwrap())).unwrap();
            }
        }
        to
    };
    let (a, _intact, c, bytes) = (copy("a-cut"), copy("b-intact"), copy("c-nan"), copy("d-bytes"));
    let lines: Vec<String> = std::fs::read_to_string(a.join("episodes.csv"))
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect();
    assert!(lines.len() > 6);
    std::fs::write(a.join("episodes.csv"), lines[..5].join("\n") + "\n").unwrap();
    let mut nan = lines.clone();
    let mut f: Vec<String> = nan[3].split(',').map(str::to_string).collect();
    f[2] = "NaN".into();
    nan[3] = f.join(",");
    std::fs::write(c.join("episodes.csv"), nan.join("\n") + "\n").unwrap();
    std::fs::write(bytes.join("config.toml"), [0xff, 0xfe, 0x00, 0x9c, 0x12]).unwrap();
    let o = ok(deer()
        .arg("report")
        .arg(d.join("copies"))
        .arg("--out")
        .arg(d.join("rep"))
        .output()
        .unwrap());
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let skipped = j["skipped"].to_string();
    assert!(
        skipped.contains("a-cut") && skipped.contains("summary.json counts"),
        "{skipped}"
    );
    assert!(
        skipped.contains("c-nan") && skipped.contains("not finite"),
        "{skipped}"
    );
    assert!(
        skipped.contains("d-bytes") && skipped.contains("not UTF-8 text"),
        "{skipped}"
    );
    assert!(!skipped.contains("b-intact"), "{skipped}");
    assert_eq!(j["runs"], 1, "{j}");
}

#[test]
fn a_config_of_random_bytes_says_it_is_not_text() {
    let d = tmp("bytes");
    let p = d.join("c.toml");
    std::fs::write(&p, [0xff, 0xfe, 0x00, 0x9c, 0x12]).unwrap();
    let e = fails(deer().args(["train", "--config"]).arg(&p).output().unwrap());
    assert!(e.contains("not UTF-8 text"), "{e}");
}

/// A write that fails halfway (a file-size limit here, as a full disk would) names the file, leaves no
/// partial checkpoint and keeps the last good one.
#[test]
fn a_failing_checkpoint_write_names_the_file_and_leaves_no_partial_file() {
    use std::os::unix::process::CommandExt;
    let d = tmp("disk");
    let cfg = config(&d, "");
    let out = d.join("runs");
    ok(train(&cfg, &out, &["total_steps=300"]));
    let run = only_run(&out);
    let good = std::fs::read(run.join("checkpoint.bin")).unwrap();
    let mut c = deer();
    c.args(["train", "--resume"]).arg(&run).args([
        "--set",
        "total_steps=600",
        "--set",
        "train.checkpoint_every=0",
    ]);
    let limit = (good.len() / 2) as libc::rlim_t;
    // SAFETY: setrlimit and signal in the forked child before exec.
    unsafe {
        c.pre_exec(move || {
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            let r = libc::rlimit {
                rlim_cur: limit,
                rlim_max: limit,
            };
            libc::setrlimit(libc::RLIMIT_FSIZE, &r);
            Ok(())
        });
    }
    let e = fails(c.output().unwrap());
    assert!(
        e.contains("checkpoint.bin.tmp") && e.contains("partial file was removed"),
        "{e}"
    );
    assert!(!run.join("checkpoint.bin.tmp").exists());
    assert_eq!(
        std::fs::read(run.join("checkpoint.bin")).unwrap(),
        good,
        "the last good checkpoint changed"
    );
}

#[test]
fn suspicious_schedules_warn_or_are_refused() {
    let d = tmp("sched");
    let cfg = config(&d, "");
    let out = d.join("runs");
    let o = ok(train(
        &cfg,
        &out,
        &["train.learning_starts=5000", "total_steps=600"],
    ));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("WARN") && e.contains("no gradient step"), "{e}");
    let run = only_run(&out);
    let e = fails(
        deer()
            .args(["train", "--resume"])
            .arg(&run)
            .args(["--set", "total_steps=400"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("at step 600 already"), "{e}");
}

#[test]
fn bad_seed_lists_are_refused_at_once() {
    let grid = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/quick/main.toml");
    let e = fails(
        deer()
            .arg("sweep")
            .arg(&grid)
            .args(["--seeds", "0,0", "--list"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("seed 0 appears more than once"), "{e}");
    let t = Instant::now();
    let e = fails(
        deer()
            .arg("sweep")
            .arg(&grid)
            .args(["--seeds", "0-100000000", "--list"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("more than 10000 seeds"), "{e}");
    assert!(t.elapsed() < Duration::from_secs(5));
}

/// SIGHUP (a closed terminal) stops a run with a checkpoint, as SIGTERM and Ctrl-C do.
#[test]
fn sighup_writes_a_checkpoint() {
    let d = tmp("hup");
    let cfg = config(&d, "");
    let out = d.join("runs");
    let mut child = deer()
        .args(["train", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .args([
            "--set",
            "total_steps=1000000",
            "--set",
            "train.checkpoint_every=0",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // let it start learning, then hang up
    let t = Instant::now();
    loop {
        if let Ok(mut rd) = std::fs::read_dir(&out)
            && let Some(Ok(e)) = rd.next()
            && std::fs::metadata(e.path().join("metrics.csv")).is_ok_and(|m| m.len() > 200)
        {
            break;
        }
        assert!(
            t.elapsed() < Duration::from_secs(120),
            "the run never started learning"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGHUP) };
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{status}");
    let run = only_run(&out);
    assert!(deer::checkpoint::Reader::open(&run.join("checkpoint.bin")).is_ok());
}

/// Probing for a GPU on a machine without a desktop session prints none of Mesa's noise.
#[test]
fn probing_for_a_gpu_prints_no_mesa_noise() {
    let d = tmp("noise");
    let cfg = config(&d, "");
    let o = ok(deer()
        .args(["train", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(d.join("runs"))
        .args([
            "--set",
            "total_steps=300",
            "--set",
            "replay.sampler=\"deer\"",
            "--set",
            "train.device=\"auto\"",
        ])
        .env_remove("XDG_RUNTIME_DIR")
        .output()
        .unwrap());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!e.contains("XDG_RUNTIME_DIR"), "{e}");
}

/// A sweep killed with SIGKILL takes its running children with it (they checkpoint on the way out),
/// so a rerun resumes them alone.
#[test]
fn a_killed_sweep_leaves_no_orphans() {
    let d = tmp("sweep");
    let base = config(&d, "");
    let text = std::fs::read_to_string(&base)
        .unwrap()
        .replace("total_steps = 1200", "total_steps = 200000")
        .replace("checkpoint_every = 300", "checkpoint_every = 0");
    std::fs::write(&base, text).unwrap();
    let grid = d.join("g.toml");
    std::fs::write(&grid, "name = \"g\"\nconfigs = [\"c.toml\"]\n").unwrap();
    let out = d.join("runs");
    let mut parent = deer()
        .arg("sweep")
        .arg(&grid)
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // wait for the child to hold its run directory
    let t = Instant::now();
    let lock = loop {
        let found = std::fs::read_dir(out.join("g")).ok().and_then(|rd| {
            rd.flatten()
                .map(|e| e.path().join(".lock"))
                .find(|p| std::fs::read_to_string(p).is_ok_and(|s| !s.trim().is_empty()))
        });
        if let Some(p) = found {
            break p;
        }
        assert!(t.elapsed() < Duration::from_secs(60), "no run started");
        std::thread::sleep(Duration::from_millis(20));
    };
    let child: i32 = std::fs::read_to_string(&lock).unwrap().trim().parse().unwrap();
    parent.kill().unwrap();
    parent.wait().unwrap();
    // the child gets SIGTERM from the kernel and stops with a checkpoint
    let t = Instant::now();
    // SAFETY: kill(pid, 0) only checks that the process exists.
    while unsafe { libc::kill(child, 0) } == 0 {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "child {child} outlived its sweep"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(lock.parent().unwrap().join("checkpoint.bin").is_file());
}

/// kill -9 at random moments, resumed each time: the finished run's episodes.csv equals an
/// uninterrupted run's.
#[test]
fn random_kills_and_resumes_give_the_uninterrupted_run() {
    let d = tmp("kills");
    let cfg = config(&d, "");
    let straight = d.join("straight");
    ok(train(&cfg, &straight, &[]));
    let want = std::fs::read_to_string(only_run(&straight).join("episodes.csv")).unwrap();
    let out = d.join("killed");
    let mut rng = Rng::new(4, 4);
    let mut run: Option<PathBuf> = None;
    for round in 0..4 {
        let mut c = deer();
        match &run {
            None => c.args(["train", "--config"]).arg(&cfg).arg("--out").arg(&out),
            Some(r) => c.args(["train", "--resume"]).arg(r),
        };
        let mut child = c.stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
        std::thread::sleep(Duration::from_millis(300 + rng.below(1200)));
        let _ = child.kill();
        let _ = child.wait();
        if run.is_none() {
            run = std::fs::read_dir(&out)
                .ok()
                .and_then(|mut rd| rd.next())
                .map(|e| e.unwrap().path());
        }
        let has_ckpt = run
            .as_ref()
            .is_some_and(|r| r.join("checkpoint.bin").is_file() || r.join("checkpoint.bin.prev").is_file());
        if !has_ckpt {
            // killed before the first checkpoint: start over
            let _ = std::fs::remove_dir_all(&out);
            run = None;
        }
        eprintln!("round {round}: killed, checkpoint {has_ckpt}");
    }
    match &run {
        Some(r) => ok(deer().args(["train", "--resume"]).arg(r).output().unwrap()),
        None => ok(train(&cfg, &out, &[])),
    };
    let got = std::fs::read_to_string(only_run(&out).join("episodes.csv")).unwrap();
    assert_eq!(
        got, want,
        "the killed-and-resumed run differs from the uninterrupted one"
    );
}
