//! Fault injection: impossible sizes, corrupt checkpoints, a second writer, a killed sweep, diverging
//! training, out-of-range physics, bad rollout input, damaged logs under `deer report`, a failing
//! disk, signals. Each case must end in a clear error (non-zero exit, no backtrace, no partial file)
//! or a warning where the run is still meaningful; plus a randomised kill -9 / resume loop and a
//! randomised byte-flip loop on checkpoints.

use std::path::{Path, PathBuf};
use std::process::{Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{deer, fails, ok, only_run, tmp};

use deer::rng::Rng;

fn config(dir: &Path, extra: &str) -> PathBuf {
    common::tiny_hopper(dir, extra)
}

fn train(cfg: &Path, out: &Path, set: &[&str]) -> Output {
    common::train_output(cfg, out, set)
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

/// Two flags that set the seed are refused naming both (once `--set seed=6` was silently dropped
/// for `--seed 5`).
#[test]
fn two_seeds_are_refused_naming_both() {
    let d = tmp("two-seeds");
    let mut c = deer();
    c.args(["train", "--config"])
        .arg(config(&d, ""))
        .arg("--out")
        .arg(d.join("runs"));
    c.args(["--seed", "5", "--set", "seed=6"]);
    let e = fails(c.output().unwrap());
    assert!(e.contains("--seed 5 and --set seed=6 both set the seed"), "{e}");
    assert!(!d.join("runs").exists(), "a refused start left a run directory");
}

/// Reads are of regular files only, each under a cap: a device as the config is refused at once
/// (it once read /dev/zero until the machine ran out of memory), and a FIFO in place of a run's
/// log is refused instead of blocking the resume (it once waited forever in `open`, deaf to
/// SIGTERM, holding the run's lock).
#[test]
fn devices_and_fifos_are_refused_not_read() {
    let e = fails(
        deer()
            .args(["config", "show", "--config", "/dev/zero"])
            .output()
            .unwrap(),
    );
    assert!(
        e.contains("/dev/zero: is a character device; deer reads only regular files"),
        "{e}"
    );
    let d = tmp("fifo");
    let out = d.join("runs");
    ok(train(&config(&d, ""), &out, &["total_steps=400"]));
    let run = only_run(&out);
    let log = run.join("metrics.csv");
    std::fs::remove_file(&log).unwrap();
    let c = std::ffi::CString::new(log.to_str().unwrap()).unwrap();
    // SAFETY: a valid NUL-terminated path; mkfifo only creates the node
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let mut report = deer();
    report
        .args(["report"])
        .arg(&out)
        .arg("--out")
        .arg(d.join("report"));
    let o = report.output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
    assert!(text.contains("metrics.csv: is a FIFO"), "{text}");
    let mut cmd = deer();
    cmd.args(["train", "--resume"])
        .arg(&run)
        .args(["--set", "total_steps=600"]);
    let text = fails(cmd.output().unwrap());
    assert!(text.contains("metrics.csv: is a FIFO"), "{text}");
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
    // refused before the list is expanded (10^8 runs would take minutes and gigabytes): a hang
    // guard, not a speed target
    assert!(t.elapsed() < Duration::from_secs(60));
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
        std::thread::sleep(Duration::from_millis(30));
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
    // every kill may have come before the first checkpoint: then one more, after it, so that the
    // test always ends with a resume
    let run = match run {
        Some(r) => r,
        None => {
            let mut c = deer();
            c.args(["train", "--config"]).arg(&cfg).arg("--out").arg(&out);
            let mut child = c.stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
            let t = Instant::now();
            let r = loop {
                let found = std::fs::read_dir(&out)
                    .ok()
                    .and_then(|mut rd| rd.next())
                    .map(|e| e.unwrap().path());
                if let Some(r) = found.filter(|r| r.join("checkpoint.bin").is_file()) {
                    break r;
                }
                assert!(t.elapsed() < Duration::from_secs(300), "no checkpoint written");
                std::thread::sleep(Duration::from_millis(10));
            };
            let _ = child.kill();
            let _ = child.wait();
            r
        }
    };
    ok(deer().args(["train", "--resume"]).arg(&run).output().unwrap());
    let got = std::fs::read_to_string(only_run(&out).join("episodes.csv")).unwrap();
    assert_eq!(
        got, want,
        "the killed-and-resumed run differs from the uninterrupted one"
    );
}

// ---- The second hostile probe (docs/testing.md, "The probe"): each failed before its mend. ----

/// Wait until a run directory under `out` has a metrics.csv row with a loss in it (learning began).
fn wait_learning(out: &Path) -> PathBuf {
    let t = Instant::now();
    loop {
        if let Ok(rd) = std::fs::read_dir(out) {
            for e in rd.flatten() {
                let rows = std::fs::read_to_string(e.path().join("metrics.csv")).unwrap_or_default();
                if rows
                    .lines()
                    .skip(1)
                    .any(|l| l.split(',').nth(1).is_some_and(|q| !q.is_empty()))
                {
                    return e.path();
                }
            }
        }
        assert!(
            t.elapsed() < Duration::from_secs(120),
            "the run never started learning"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn spawn_train(cfg: &Path, out: &Path, set: &[&str]) -> std::process::Child {
    let mut c = deer();
    c.args(["train", "--config"]).arg(cfg).arg("--out").arg(out);
    for s in set {
        c.args(["--set", s]);
    }
    c.stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap()
}

/// Probe 1 and 2: two runs started together into one --out get a directory each, and neither
/// rewrites the other's config.toml (they shared one directory when started in the same second).
#[test]
fn runs_started_together_never_share_a_directory() {
    let d = tmp("same-second");
    let cfg = config(&d, "");
    let out = d.join("runs");
    let kids: Vec<_> = ["0.5", "0.9"]
        .iter()
        .map(|g| spawn_train(&cfg, &out, &["total_steps=300", &format!("agent.gamma={g}")]))
        .collect();
    for k in kids {
        let o = k.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let mut gammas: Vec<f64> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| {
            deer::config::Config::load(&e.unwrap().path().join("config.toml"), &[])
                .unwrap()
                .agent
                .gamma
        })
        .collect();
    gammas.sort_by(f64::total_cmp);
    assert_eq!(gammas, [0.5, 0.9]);
}

/// Probe 3: two `deer collect` at once write two well-formed episodes.csv.
#[test]
fn concurrent_collects_write_their_own_logs() {
    let d = tmp("collect");
    let cfg = config(&d, "");
    let out = d.join("runs");
    let kids: Vec<_> = (0..2)
        .map(|_| {
            deer()
                .args(["collect", "--config"])
                .arg(&cfg)
                .arg("--out")
                .arg(&out)
                .args(["--set", "total_steps=3000"])
                .output()
                .unwrap()
        })
        .collect();
    for o in &kids {
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        // stdout is the JSON summary alone (progress goes to stderr)
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(j["env_steps"], 3000);
    }
    let dirs: Vec<PathBuf> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(dirs.len(), 2, "{dirs:?}");
    for dir in dirs {
        let text = std::fs::read_to_string(dir.join("episodes.csv")).unwrap();
        let steps: Vec<u64> = text
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap().parse().unwrap())
            .collect();
        assert!(
            steps.windows(2).all(|w| w[0] <= w[1]),
            "steps go backwards in {}",
            dir.display()
        );
    }
}

/// Probe 4: a checkpoint copied in from another run is refused, and so are logs that are not the
/// ones the checkpoint recorded; rows written after a checkpoint are cut back, and said so.
#[test]
fn a_foreign_checkpoint_or_log_is_refused() {
    let d = tmp("foreign");
    let cfg = config(&d, "");
    let (a, b) = (d.join("a"), d.join("b"));
    ok(train(&cfg, &a, &["total_steps=600"]));
    ok(train(&cfg, &b, &["total_steps=600", "train.log_every=50"]));
    let (ra, rb) = (only_run(&a), only_run(&b));
    let mine = std::fs::read(ra.join("checkpoint.bin")).unwrap();
    std::fs::copy(rb.join("checkpoint.bin"), ra.join("checkpoint.bin")).unwrap();
    let resume = |set: &str| {
        deer()
            .args(["train", "--resume"])
            .arg(&ra)
            .args(["--set", set])
            .output()
            .unwrap()
    };
    let e = fails(resume("total_steps=800"));
    assert!(e.contains("belongs to another run"), "{e}");
    // the run's own checkpoint, but an episodes.csv edited before the checkpoint's end
    std::fs::write(ra.join("checkpoint.bin"), &mine).unwrap();
    let ep = ra.join("episodes.csv");
    let good = std::fs::read_to_string(&ep).unwrap();
    std::fs::write(&ep, good.replacen(",0,", ",1,", 1)).unwrap();
    let e = fails(resume("total_steps=800"));
    assert!(
        e.contains("episodes.csv") && e.contains("not the ones the checkpoint recorded"),
        "{e}"
    );
    // rows after the checkpoint (a crash after it): cut back, with a word on stderr
    std::fs::write(&ep, format!("{good}601,0,1.0,5,0\n")).unwrap();
    let o = ok(resume("total_steps=700"));
    assert!(String::from_utf8_lossy(&o.stderr).contains("cut back to the checkpoint"));
    assert!(!std::fs::read_to_string(&ep).unwrap().contains("601,0,1.0,5,0"));
}

/// Probe 5: a closed stderr pipe (`deer train ... 2>&1 | head -2`) does not stop training.
#[test]
fn a_closed_progress_pipe_does_not_stop_training() {
    use std::io::BufRead;
    let d = tmp("pipe");
    let cfg = config(&d, "");
    let out = d.join("runs");
    let mut child = deer()
        .args(["train", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .args(["--set", "total_steps=1200"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(child.stderr.take().unwrap()).lines();
    lines.next();
    drop(lines);
    let status = child.wait().unwrap();
    assert!(status.success(), "{status}");
    let run = only_run(&out);
    assert!(run.join("checkpoint.bin").is_file() && run.join("summary.json").is_file());
}

/// Probe 6: GNU timeout signals the process and its group, so one stop can arrive twice at once;
/// it is one stop request (a checkpoint, exit 130), not a kill.
#[test]
fn two_stop_signals_at_once_are_one_stop() {
    let d = tmp("twice");
    let cfg = config(&d, "");
    let out = d.join("runs");
    // long steps (300 gradient steps each), so the second signal lands while the first is handled
    let set = [
        "total_steps=1000000",
        "train.checkpoint_every=0",
        "train.replay_ratio=300",
        "train.learning_starts=16",
        "train.log_every=20",
    ];
    let mut child = spawn_train(&cfg, &out, &set);
    wait_learning(&out);
    for _ in 0..2 {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
        // far apart enough that the kernel does not merge them, well inside signals::SAME_STOP
        std::thread::sleep(Duration::from_millis(30));
    }
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{status}");
    assert!(deer::checkpoint::Reader::open(&only_run(&out).join("checkpoint.bin")).is_ok());
}

/// Probes 7, 8, 10, 11, 15: bad values are refused before a run directory exists, naming the key.
#[test]
fn bad_values_of_the_probe_are_refused_naming_the_key() {
    let d = tmp("values");
    let cfg = config(&d, "");
    let out = d.join("runs");
    for (set, what) in [
        ("agent={gamma=0.5}", "set its keys one by one"),
        ("agent.target_entropy=nan", "agent.target_entropy"),
        (
            "train.learning_starts=10",
            "train.learning_starts = 10 is below agent.batch_size = 16",
        ),
        ("seed=9223372036854775808", "out of range"),
    ] {
        let e = fails(train(&cfg, &out, &[set]));
        assert!(e.contains(what), "--set {set}: {e}");
    }
    let e = fails(
        deer()
            .args(["train", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .args(["--seed", "9223372036854775808"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("seed = 9223372036854775808 is out of range"), "{e}");
    let e = fails(
        deer()
            .args(["collect", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .args(["--seed", "18446744073709551615"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("out of range"), "{e}");
    assert!(
        !out.exists() || std::fs::read_dir(&out).unwrap().next().is_none(),
        "a run directory was left"
    );
    let e = fails(deer().args(["bench", "update", "--steps", "0"]).output().unwrap());
    assert!(e.contains("at least 1"), "{e}");
    // a warning on a file carries no colour codes; an uneven budget says where the run ends
    let o = ok(train(
        &cfg,
        &out,
        &["total_steps=301", "env.num_envs=3", "train.learning_starts=300"],
    ));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("ends at step 303") && !e.contains('\u{1b}'), "{e}");
}

/// Probes 9, 13, 14, 15: deer eval runs only the run's own policy, never writes into the run, and
/// reads --physics strictly; a checkpoint path that is not a file stops a resume at once.
#[test]
fn eval_and_resume_refuse_what_is_not_the_runs() {
    let d = tmp("eval");
    let cfg = config(&d, "");
    let (a, b) = (d.join("a"), d.join("b"));
    ok(train(&cfg, &a, &["total_steps=300"]));
    ok(train(&cfg, &b, &["total_steps=300", "agent.hidden=[8, 8]"]));
    let (ra, rb) = (only_run(&a), only_run(&b));
    let eval = |run: &Path, args: &[&str]| {
        deer()
            .arg("eval")
            .arg(run)
            .args(["--episodes", "1"])
            .args(args)
            .output()
            .unwrap()
    };
    let ep = std::fs::read(ra.join("episodes.csv")).unwrap();
    let inside = ra.join("episodes.csv");
    let e = fails(eval(&ra, &["--out", inside.to_str().unwrap()]));
    assert!(e.contains("inside the run directory"), "{e}");
    assert_eq!(std::fs::read(&inside).unwrap(), ep);
    for bad in ["friction=0.5,friction=2", "friction=0.5,,damping=2"] {
        let e = fails(eval(&ra, &["--physics", bad]));
        assert!(e.contains("twice") || e.contains("empty item"), "{bad}: {e}");
    }
    std::fs::copy(rb.join("policy.safetensors"), ra.join("policy.safetensors")).unwrap();
    let e = fails(eval(&ra, &[]));
    assert!(e.contains("not this run's"), "{e}");
    std::fs::remove_file(ra.join("checkpoint.bin")).unwrap();
    std::fs::create_dir(ra.join("checkpoint.bin")).unwrap();
    let e = fails(
        deer()
            .args(["train", "--resume"])
            .arg(&ra)
            .args(["--set", "total_steps=600"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("is not a file"), "{e}");
}

/// Probe 12: a log write that fails (the disk is full) names the file.
#[test]
fn a_failing_log_write_names_the_file() {
    use std::os::unix::process::CommandExt;
    let d = tmp("full");
    let cfg = config(&d, "");
    let out = d.join("runs");
    ok(train(&cfg, &out, &["total_steps=300"]));
    let run = only_run(&out);
    let biggest_log = ["episodes.csv", "metrics.csv"]
        .iter()
        .map(|f| std::fs::metadata(run.join(f)).unwrap().len())
        .max()
        .unwrap();
    let mut c = deer();
    c.args(["train", "--resume"]).arg(&run).args([
        "--set",
        "total_steps=100000",
        "--set",
        "train.checkpoint_every=0",
    ]);
    let limit = (biggest_log + 300) as libc::rlim_t;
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
    assert!(e.contains("writing") && e.contains(run.to_str().unwrap()), "{e}");
}

/// The architecture probe: --device and --priority-backend reach a branch and a resume (a branch
/// dropped both and kept the trunk's train.*).
#[test]
fn every_kind_of_start_takes_the_device_flags() {
    let d = tmp("flags");
    let cfg = config(&d, "log_rewards = true\n");
    let (t, b) = (d.join("t"), d.join("b"));
    ok(train(&cfg, &t, &["total_steps=300"]));
    let trunk = only_run(&t);
    let o = deer()
        .args(["train", "--branch"])
        .arg(&trunk)
        .arg("--out")
        .arg(&b)
        .args(["--set", "total_steps=400", "--set", "replay.sampler=deer"])
        .args([
            "--set",
            "train.device=\"wgpu\"",
            "--set",
            "train.priority_backend=\"gpu\"",
        ])
        .args(["--device", "cpu", "--priority-backend", "cpu"])
        .output()
        .unwrap();
    ok(o);
    let branch = only_run(&b);
    let dev = std::fs::read_to_string(branch.join("device.txt")).unwrap();
    assert!(
        dev.starts_with("cpu\n") && dev.contains("priority refresh: priority_backend = cpu"),
        "{dev}"
    );
    ok(deer()
        .args(["train", "--resume"])
        .arg(&branch)
        .args(["--set", "total_steps=500", "--set", "train.device=\"wgpu\""])
        .args(["--device", "cpu", "--priority-backend", "cpu"])
        .output()
        .unwrap());
    let dev = std::fs::read_to_string(branch.join("device.txt")).unwrap();
    assert!(
        dev.starts_with("cpu\n") && dev.contains("priority_backend = cpu"),
        "{dev}"
    );
}
