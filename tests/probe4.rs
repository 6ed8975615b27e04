//! The fourth hostile probe's findings (docs/testing.md, "Fourth pass"), one test per class: names
//! that become paths, writes through links, refused starts that changed a run, what a config may
//! hold, grids that loop or name one experiment twice, and the report's and the family's inputs.
//! Each failed on the build before its mend (`DEER_TEST_BIN=<that build> cargo test --test probe4`).

use std::path::{Path, PathBuf};

mod common;
use common::{fails, ok, run as deer, tmp};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A tiny IDP SAC run config (uniform replay, 400 steps, checkpoints every 200, rewards logged).
fn tiny(dir: &Path) -> PathBuf {
    let p = dir.join("tiny.toml");
    std::fs::write(
        &p,
        "total_steps = 400\n[env]\ntask = \"inverted-double-pendulum-v4\"\n[agent]\nhidden = [16, 16]\nbatch_size = 32\n\
         [replay]\ncapacity = 2000\n[train]\nlearning_starts = 100\ndevice = \"cpu\"\nlog_every = 100\n\
         checkpoint_every = 200\nlog_rewards = true\n",
    )
    .unwrap();
    p
}

/// One finished tiny run under `dir/runs`.
fn finished_run(dir: &Path) -> PathBuf {
    let out = dir.join("runs");
    ok(deer(&["train", "--config", s(&tiny(dir)), "--out", s(&out)]));
    common::only_run(&out)
}

/// Every file under `dir` with its bytes (links followed), for "nothing changed".
fn contents(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(contents(&p));
        } else {
            out.push((p.clone(), std::fs::read(&p).unwrap()));
        }
    }
    out.sort();
    out
}

/// Item 1: A grid's run names are folder names: an arm, a prefix or a selection that holds a path or a
/// line break is refused before anything is created.
#[test]
fn names_that_would_be_paths_are_refused() {
    let dir = tmp("names");
    std::fs::write(
        dir.join("trunk.toml"),
        std::fs::read_to_string(tiny(&dir)).unwrap(),
    )
    .unwrap();
    std::fs::write(
        dir.join("trunks.toml"),
        "name = \"t\"\nconfigs = [\"trunk.toml\"]\n",
    )
    .unwrap();
    std::fs::write(dir.join("sel.txt"), "1.0 5 ../../../up+uniform\n").unwrap();
    let out = dir.join("X/inner");
    for arm in [
        "\"../../../escaped+uniform\"",
        "{ selection = \"sel.txt\" }",
        "{ selection = \"sel.txt\", prefix = \"q/../../..\" }",
        "\"a\\nb+uniform\"",
    ] {
        let g = dir.join("g.toml");
        std::fs::write(
            &g,
            format!("name = \"g\"\ntrunk = \"trunks.toml\"\nset = {{ total_steps = 500 }}\narms = [{arm}]\n"),
        )
        .unwrap();
        let e = fails(deer(&[
            "sweep",
            s(&g),
            "--seeds",
            "0",
            "--out",
            s(&out),
            "--list",
        ]));
        assert!(e.contains("not a plain folder name"), "{arm}: {e}");
        let e = fails(deer(&["sweep", s(&g), "--seeds", "0", "--out", s(&out)]));
        assert!(e.contains("not a plain folder name"), "{arm}: {e}");
    }
    assert!(!dir.join("X").exists(), "a refused grid created folders");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Item 2: A run directory copied as links (`cp -as`) is refused by `--resume` before anything is
/// written: the run it points at stays byte for byte.
#[test]
fn resume_never_writes_through_links() {
    let dir = tmp("links");
    let run = finished_run(&dir);
    let copy = dir.join("copy");
    let cp = std::process::Command::new("cp")
        .args(["-as", s(&run), s(&copy)])
        .status()
        .unwrap();
    assert!(cp.success());
    let before = contents(&run);
    let e = fails(deer(&["train", "--resume", s(&copy), "--set", "total_steps=800"]));
    assert!(e.contains("symbolic link"), "{e}");
    assert_eq!(contents(&run), before, "the linked run changed");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Item 3: `deer report --out DIR` refuses a DIR whose report.md is a link, leaving its target alone.
#[test]
fn report_never_writes_through_a_link() {
    let dir = tmp("report-link");
    let run = finished_run(&dir);
    let out = dir.join("rep");
    std::fs::create_dir_all(&out).unwrap();
    let outside = dir.join("outside.txt");
    std::fs::write(&outside, "mine\n").unwrap();
    std::os::unix::fs::symlink(&outside, out.join("report.md")).unwrap();
    let e = fails(deer(&["report", s(&run), "--out", s(&out)]));
    assert!(e.contains("symbolic link"), "{e}");
    assert_eq!(std::fs::read_to_string(&outside).unwrap(), "mine\n");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// 4-5. A refused `--resume` changes nothing, and a garbage provenance refuses the start (the run
/// could not be reported): a directory in its place, bytes that are not JSON or UTF-8, an emptied
/// file; `--branch` refuses a trunk whose provenance does not read.
#[test]
fn a_provenance_that_does_not_read_refuses_the_start_and_changes_nothing() {
    let dir = tmp("provenance");
    let run = finished_run(&dir);
    let prov = run.join("provenance.jsonl");
    let good = std::fs::read(&prov).unwrap();
    let garbage: [&[u8]; 3] = [b"not json\n", b"\xff\xfe\x00\n", b""];
    for g in garbage {
        std::fs::write(&prov, g).unwrap();
        let before = contents(&run);
        let e = fails(deer(&["train", "--resume", s(&run), "--set", "total_steps=600"]));
        assert!(e.contains("provenance"), "{e}");
        assert_eq!(contents(&run), before, "a refused resume changed the run");
        let e = fails(deer(&[
            "train",
            "--branch",
            s(&run),
            "--set",
            "total_steps=600",
            "--out",
            s(&dir.join("b")),
        ]));
        assert!(e.contains("provenance"), "{e}");
    }
    std::fs::remove_file(&prov).unwrap();
    std::fs::create_dir(&prov).unwrap();
    let cfg = std::fs::read(run.join("config.toml")).unwrap();
    let e = fails(deer(&["train", "--resume", s(&run), "--set", "total_steps=600"]));
    assert!(e.contains("provenance"), "{e}");
    assert_eq!(
        std::fs::read(run.join("config.toml")).unwrap(),
        cfg,
        "config.toml rewritten by a refused resume"
    );
    std::fs::remove_dir(&prov).unwrap();
    std::fs::write(&prov, good).unwrap();
    ok(deer(&["train", "--resume", s(&run), "--set", "total_steps=600"]));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Item 6: What deer accepts it can read back: a schedule of more changes than a run can use is refused
/// by name, and the largest accepted config round-trips through config.toml.
#[test]
fn a_config_deer_accepts_reads_back() {
    let dir = tmp("big-config");
    let changes = |n: usize| {
        (0..n)
            .map(|i| format!("[[env.changes]]\nat_step = {}\ndamping_scale = 1.5\n", i + 1))
            .collect::<String>()
    };
    let base = "total_steps = 100000\n[env]\ntask = \"inverted-double-pendulum-v4\"\n";
    std::fs::write(dir.join("too.toml"), format!("{base}{}", changes(10_001))).unwrap();
    let e = fails(deer(&["config", "show", "--config", s(&dir.join("too.toml"))]));
    assert!(e.contains("env.changes has 10001 entries"), "{e}");
    let text = format!("{base}{}", changes(10_000));
    let cfg = deer::config::Config::parse(&text, &[]).unwrap();
    let back = deer::config::Config::parse(&cfg.to_toml(), &[]).unwrap();
    assert_eq!(back, cfg);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Item 7: An --out too long for a run's files is refused before anything is created.
#[test]
fn an_out_too_long_for_a_run_leaves_nothing() {
    let dir = tmp("long-out");
    let out = dir
        .join("a".repeat(200))
        .join("b".repeat(200))
        .join("c".repeat(3500));
    let e = fails(deer(&["train", "--config", s(&tiny(&dir)), "--out", s(&out)]));
    assert!(e.contains("too long"), "{e}");
    assert!(
        !dir.join("a".repeat(200)).exists(),
        "a refused start created folders"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Item 8: A grid that is its own trunk, or a cycle of trunks, is refused by name (it overflowed the
/// stack).
#[test]
fn trunk_cycles_are_refused() {
    let dir = tmp("cycle");
    std::fs::write(
        dir.join("self.toml"),
        "name = \"s\"\ntrunk = \"self.toml\"\narms = [\"m+uniform\"]\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("a.toml"),
        "name = \"a\"\ntrunk = \"b.toml\"\narms = [\"m+uniform\"]\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("b.toml"),
        "name = \"b\"\ntrunk = \"a.toml\"\narms = [\"m+uniform\"]\n",
    )
    .unwrap();
    for g in ["self.toml", "a.toml"] {
        let e = fails(deer(&[
            "sweep",
            s(&dir.join(g)),
            "--seeds",
            "0",
            "--out",
            s(&dir.join("o")),
            "--list",
        ]));
        assert!(e.contains("cycle"), "{g}: {e}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Item 10: Runs that differ in a list-valued key (`agent.hidden`): every CSV row of the report has its
/// header's column count, Tables 3 and 4 name the setting, and `deer family` reads the report back.
/// (Tables 1 and 2 still key their rows by sampler alone: docs/testing.md, "Fourth pass".)
#[test]
fn list_valued_settings_keep_the_report_csvs_whole() {
    let dir = tmp("lists");
    let out = dir.join("runs");
    let cfg = tiny(&dir);
    let change = "env.changes=[{at_step = 250, damping_scale = 5.0}]";
    for (sampler, hidden) in [
        ("per", "[16, 16]"),
        ("per", "[24, 24]"),
        ("deer", "[16, 16]"),
        ("deer", "[24, 24]"),
    ] {
        ok(deer(&[
            "train",
            "--config",
            s(&cfg),
            "--out",
            s(&out),
            "--set",
            &format!("replay.sampler={sampler}"),
            "--set",
            &format!("agent.hidden={hidden}"),
            "--set",
            change,
        ]));
    }
    let rep = dir.join("rep");
    ok(deer(&["report", s(&out), "--out", s(&rep), "--holm", "per"]));
    for t in [
        "table1_convergence",
        "table2_time_per_step",
        "table3_adaptation",
        "table4_paired_differences",
    ] {
        let text = std::fs::read_to_string(rep.join(format!("{t}.csv"))).unwrap();
        let mut rd = csv::ReaderBuilder::new().from_reader(text.as_bytes());
        let width = rd.headers().unwrap().len();
        for r in rd.records() {
            let r = r.unwrap_or_else(|e| panic!("{t}: {e}"));
            assert_eq!(r.len(), width, "{t}: {r:?}");
        }
        // every table keyed by the full setting: the two PER rows differ in their variant, and
        // Table 2 names the schedule
        assert!(text.contains("hidden"), "{t} names no hidden size:\n{text}");
    }
    let t2 = std::fs::read_to_string(rep.join("table2_time_per_step.csv")).unwrap();
    assert!(
        t2.starts_with("task,algo,total_steps,changes,") && t2.contains(",250:1:5,"),
        "{t2}"
    );
    ok(deer(&["family", s(&rep), "--out", s(&dir.join("fam"))]));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Items 16 and 18: `deer family` counts a report once (named twice, or through a link) and takes only
/// p-values in [0, 1]; `deer report --holm S` with no run of S is refused.
#[test]
fn a_family_counts_each_report_once_and_reads_only_p_values() {
    let dir = tmp("family");
    let rep = dir.join("rep");
    std::fs::create_dir_all(&rep).unwrap();
    let header = "task,algo,total_steps,changes,sampler,baseline,seeds,after_mean,after_lo,after_hi,early_mean,early_lo,early_hi,better,after_t_lo,after_t_hi,after_p,pairs_80,holm_p";
    let row = |p: &str, h: &str| format!("t,sac,100,50:1:2,deer,per,10,5,1,9,2,0,4,8,1,9,{p},10,{h}");
    std::fs::write(
        rep.join("table4_paired_differences.csv"),
        format!("{header}\n{}\n", row("0.01", "0.02")),
    )
    .unwrap();
    std::os::unix::fs::symlink(&rep, dir.join("alias")).unwrap();
    for again in [&rep, &dir.join("alias")] {
        let e = fails(deer(&["family", s(&rep), s(again), "--out", s(&dir.join("f"))]));
        assert!(e.contains("again"), "{e}");
    }
    for (p, h) in [("0.01", "NaN"), ("0.01", "-3"), ("7.5", "0.5")] {
        std::fs::write(
            rep.join("table4_paired_differences.csv"),
            format!("{header}\n{}\n", row(p, h)),
        )
        .unwrap();
        let e = fails(deer(&["family", s(&rep), "--out", s(&dir.join("f"))]));
        assert!(e.contains("not a p-value"), "{p} {h}: {e}");
    }
    let run = finished_run(&dir);
    let e = fails(deer(&[
        "report",
        s(&run),
        "--out",
        s(&dir.join("r")),
        "--holm",
        "la3p",
    ]));
    assert!(e.contains("no run of the la3p sampler"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Item 17: Setting names that contradict themselves or say nothing for their sampler are refused, and
/// two names of one experiment in a grid are refused naming both.
#[test]
fn contradictory_inert_and_duplicate_settings_are_refused() {
    use deer::experiments::grid::setting_sets;
    for bad in [
        "m+per+a0.4+a0.6",
        "m+per+b0.4+banneal",
        "m+uniform+sf",
        "m+per+first",
        "m+uniform+a0.4",
        "m+geom+e0.99",
    ] {
        assert!(setting_sets(bad).is_err(), "{bad} accepted");
    }
    let dir = tmp("dup");
    std::fs::write(
        dir.join("trunk.toml"),
        std::fs::read_to_string(tiny(&dir)).unwrap(),
    )
    .unwrap();
    std::fs::write(
        dir.join("trunks.toml"),
        "name = \"t\"\nconfigs = [\"trunk.toml\"]\n",
    )
    .unwrap();
    let g = dir.join("g.toml");
    std::fs::write(
        &g,
        "name = \"g\"\ntrunk = \"trunks.toml\"\nset = { total_steps = 500 }\narms = [\"m+per+a0.4\", \"m+per+a0.40\"]\n",
    )
    .unwrap();
    let e = fails(deer(&[
        "sweep",
        s(&g),
        "--seeds",
        "0",
        "--out",
        s(&dir.join("o")),
        "--list",
    ]));
    assert!(
        e.contains("one experiment") && e.contains("m+per+a0.4__s0") && e.contains("m+per+a0.40__s0"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Item 18: A checkpoint write whose previous copy cannot be kept (`.prev` is a directory) fails naming it
/// and leaves no scratch file.
#[test]
fn a_checkpoint_that_cannot_keep_its_previous_copy_leaves_no_scratch_file() {
    let dir = tmp("prev-dir");
    let path = dir.join("x.bin");
    let mut w = deer::checkpoint::Writer::new();
    w.array("a", &[1u64, 2, 3]);
    w.save(&path).unwrap();
    std::fs::create_dir(dir.join("x.bin.prev")).unwrap();
    std::fs::write(dir.join("x.bin.prev/keep"), "x").unwrap();
    let e = w.save(&path).unwrap_err().to_string();
    assert!(e.contains("x.bin.prev"), "{e}");
    assert!(!dir.join("x.bin.tmp").exists(), "a scratch file was left");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A link left at a checkpoint's scratch name (`x.bin.tmp` pointing outside the run) is replaced,
/// never written through.
#[test]
fn a_checkpoint_never_writes_through_a_link_at_its_scratch_name() {
    let dir = tmp("tmp-link");
    let outside = dir.join("outside.txt");
    std::fs::write(&outside, "untouched").unwrap();
    let path = dir.join("x.bin");
    std::os::unix::fs::symlink(&outside, dir.join("x.bin.tmp")).unwrap();
    let mut w = deer::checkpoint::Writer::new();
    w.array("a", &[1u64, 2, 3]);
    w.save(&path).unwrap();
    assert_eq!(std::fs::read_to_string(&outside).unwrap(), "untouched");
    assert!(path.is_file() && !dir.join("x.bin.tmp").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Item 18: Two sweeps over one trunk at once: the second waits for the trunk the first is running
/// (saying so), then runs its own branches, instead of failing "2 of 1 runs failed".
#[test]
fn a_second_sweep_over_a_running_trunk_waits_for_it() {
    let dir = tmp("shared-trunk");
    let trunk = std::fs::read_to_string(tiny(&dir))
        .unwrap()
        .replace("total_steps = 400", "total_steps = 6000");
    std::fs::write(dir.join("trunk.toml"), trunk).unwrap();
    std::fs::write(
        dir.join("trunks.toml"),
        "name = \"t\"\nconfigs = [\"trunk.toml\"]\n",
    )
    .unwrap();
    for (g, arm) in [("g1", "m+uniform"), ("g2", "m+per")] {
        let grid = format!(
            "name = \"{g}\"\ntrunk = \"trunks.toml\"\nset = {{ total_steps = 6200 }}\narms = [\"{arm}\"]\n"
        );
        std::fs::write(dir.join(format!("{g}.toml")), grid).unwrap();
    }
    let out = dir.join("o");
    let mut first = common::deer()
        .args(["sweep", s(&dir.join("g1.toml")), "--seeds", "0", "--out", s(&out)])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // the first sweep's trunk has started once its run directory holds a config
    let started = || {
        std::fs::read_dir(out.join("t"))
            .into_iter()
            .flatten()
            .flatten()
            .any(|e| e.path().join("config.toml").exists())
    };
    let t0 = std::time::Instant::now();
    while !started() {
        assert!(
            t0.elapsed().as_secs() < 120,
            "the first sweep's trunk never started"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let second = ok(deer(&[
        "sweep",
        s(&dir.join("g2.toml")),
        "--seeds",
        "0",
        "--out",
        s(&out),
    ]));
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(err.contains("which another deer process is running"), "{err}");
    assert!(first.wait().unwrap().success());
    for g in ["g1", "g2"] {
        let runs: Vec<_> = std::fs::read_dir(out.join(g))
            .unwrap()
            .flatten()
            .filter(|e| e.path().is_dir())
            .collect();
        assert_eq!(runs.len(), 1, "{g}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
