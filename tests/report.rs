//! `deer report` over synthetic run directories: Table 1's numbers against the test's own
//! computation, Table 2 from the summaries, every figure drawn, and broken runs (missing or truncated
//! CSV files, unfinished runs) skipped by name and kept out of the tables.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::tmp;

use deer::config::Config;

fn config(task: &str, algo: &str, sampler: &str, seed: u64, window: usize) -> Config {
    let text = format!(
        "seed = {seed}\ntotal_steps = 20000\n[env]\ntask = \"{task}\"\n[[env.changes]]\nat_step = 10000\ndamping_scale = 3.0\n\
         [agent]\nalgo = \"{algo}\"\n[replay]\nsampler = \"{sampler}\"\n[replay.deer.detector]\nwindow = {window}\n"
    );
    Config::parse(&text, &[]).unwrap()
}

/// A run's summary under `cfg` (its record of the task, algorithm, sampler, seed and settings):
/// 20000 total steps, `env_steps` done, 40 s of wall time split as below.
fn summary(cfg: &Config, env_steps: u64, interrupted: bool, episodes: u64) -> deer::train::summary::Summary {
    use deer::train::summary::{Summary, TimeSplit};
    Summary {
        run_dir: String::new(),
        task: cfg.env.task.name().into(),
        algo: cfg.agent.algo.name().into(),
        sampler: cfg.replay.sampler.name().into(),
        device: "cpu".into(),
        priority_sweeps: None,
        env_steps,
        total_steps: 20000,
        segment_env_steps: env_steps,
        grad_steps: env_steps,
        episodes,
        mean_return_last_20: None,
        wall_s: 40.0,
        env_steps_per_s: 500.0,
        grad_steps_per_s: 500.0,
        checkpoint_bytes: 0,
        interrupted,
        time_s: TimeSplit {
            env: 4.0,
            sample_and_priorities: 2.0,
            update: 30.0,
            deer_detector: 1.0,
            deer_batch_priorities: 0.5,
            deer_sweeps: 0.25,
            deer_leaves: 0.0,
        },
        change_points: None,
        declared_at: None,
        physics_switches: Vec::new(),
        seed: Some(cfg.seed),
        settings: Some(cfg.result_settings()),
    }
}

/// A run directory with `n` episodes whose returns follow `ret(k)`, a finished summary, and for DEER
/// a detector trace and a priority log with both regimes.
fn write_run(root: &Path, name: &str, cfg: &Config, n: usize, ret: impl Fn(usize) -> f64) -> PathBuf {
    let dir = root.join(name);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("config.toml"), cfg.to_toml()).unwrap();
    let mut ep = String::from("global_step,env_id,return,length,phase\n");
    for k in 0..n {
        let step = (k + 1) * 20000 / n;
        ep.push_str(&format!("{step},0,{},100,{}\n", ret(k), u8::from(step > 10000)));
    }
    std::fs::write(dir.join("episodes.csv"), ep).unwrap();
    summary(cfg, 20000, false, n as u64).write(&dir).unwrap();
    if cfg.replay.sampler.is_deer() {
        let mut d = String::from("global_step,stream_t,score,weight,detected,change_step\n");
        for k in 0..200u64 {
            let step = 2000 + k * 90;
            let score = if (10_500..11_000).contains(&step) {
                0.4
            } else {
                0.05
            };
            let change = if step == 10_640 { "10140" } else { "" };
            d.push_str(&format!(
                "{step},{k},{score},0.1,{},{change}\n",
                u8::from(!change.is_empty())
            ));
        }
        std::fs::write(dir.join("detector.csv"), d).unwrap();
        std::fs::create_dir_all(dir.join("priorities")).unwrap();
        let mut p = format!("{}\n", <deer::adapt::PriorityRow as deer::csvio::Row>::header());
        for k in 0..500 {
            let pre = k < 300;
            let prio = if pre { 0.9 } else { 0.2 + k as f64 * 1e-3 };
            p.push_str(&format!(
                "{k},{},{},{},0.5,0.1,{prio},{},,,\n",
                k * 30,
                u8::from(!pre),
                u8::from(pre),
                f64::powf(prio, 0.6)
            ));
        }
        std::fs::write(dir.join("priorities/step_15000.csv"), p).unwrap();
    }
    dir
}

/// `deer report ROOT --out OUT`, which must succeed; its JSON summary from stdout.
fn report(root: &Path, out: &Path) -> serde_json::Value {
    let o = Command::new(env!("CARGO_BIN_EXE_deer"))
        .args(["report", root.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64;
    (m, var.sqrt())
}

#[test]
fn report_tables_match_an_independent_computation_and_skip_broken_runs() {
    let root = tmp("runs");
    let out = root.join("report");
    // returns: seed s, episode k -> 10 k + 100 s (+ 1000 for deer): last 100 of 150 episodes
    let ret = |s: u64, bonus: f64| move |k: usize| 10.0 * k as f64 + 100.0 * s as f64 + bonus;
    let mut want = std::collections::BTreeMap::new();
    for (sampler, bonus) in [("per", 0.0), ("deer", 1000.0), ("deer-td-only", 500.0)] {
        let mut per_seed = Vec::new();
        for s in 0..3u64 {
            let n = 150;
            write_run(
                &root,
                &format!("hopper-{sampler}-s{s}"),
                &config("hopper-v4", "sac", sampler, s, 500),
                n,
                ret(s, bonus),
            );
            // the test's own figure: the mean of episodes 50..150
            per_seed.push((50..150).map(|k| ret(s, bonus)(k)).sum::<f64>() / 100.0);
        }
        want.insert(sampler.to_string(), mean_std(&per_seed));
    }
    // DEER at another window (Fig. 6), one seed
    write_run(
        &root,
        "hopper-deer-m250-s0",
        &config("hopper-v4", "sac", "deer", 0, 250),
        150,
        ret(0, 0.0),
    );
    // broken runs: missing episodes.csv, truncated episodes.csv, unfinished, a bad number
    let bad = |name: &str, seed: u64| {
        write_run(
            &root,
            name,
            &config("hopper-v4", "sac", "per", seed, 500),
            150,
            ret(seed, 0.0),
        )
    };
    let bad1 = bad("bad-missing", 7);
    std::fs::remove_file(bad1.join("episodes.csv")).unwrap();
    let bad2 = bad("bad-truncated", 8);
    let text = std::fs::read_to_string(bad2.join("episodes.csv")).unwrap();
    std::fs::write(bad2.join("episodes.csv"), &text[..text.len() - 7]).unwrap();
    let bad3 = bad("bad-unfinished", 9);
    let cfg3 = Config::parse(&std::fs::read_to_string(bad3.join("config.toml")).unwrap(), &[]).unwrap();
    summary(&cfg3, 12000, true, 150).write(&bad3).unwrap();
    let bad4 = bad("bad-number", 10);
    let text = std::fs::read_to_string(bad4.join("episodes.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut f: Vec<&str> = lines[5].split(',').collect();
    f[2] = "abc";
    lines[5] = f.join(",");
    std::fs::write(bad4.join("episodes.csv"), lines.join("\n") + "\n").unwrap();

    let j = report(&root, &out);
    assert_eq!(j["runs"], 10, "{j}");
    // every broken run named with its reason
    let skipped: Vec<String> = j["skipped"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    assert_eq!(skipped.len(), 4, "{skipped:?}");
    for (name, why) in [
        ("bad-missing", "episodes.csv: missing"),
        ("bad-truncated", "incomplete (the file was truncated)"),
        ("bad-unfinished", "stopped at step 12000 of 20000"),
        ("bad-number", "return \"abc\" is not a number"),
    ] {
        assert!(
            skipped.iter().any(|s| s.contains(name) && s.contains(why)),
            "{name}: {skipped:?}"
        );
    }
    let report_md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report_md.contains("## Skipped runs") && report_md.contains("bad-truncated"));

    // Table 1 (CSV): the same numbers as computed here; n = 3 (the broken per runs are left out)
    let csv = std::fs::read_to_string(out.join("table1_convergence.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "task,algo,total_steps,changes,sampler,window,variant,seeds,mean,std,per_seed"
    );
    let mut seen = 0;
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        let (sampler, window) = (f[4], f[5]);
        if sampler == "deer" && window == "250" {
            assert_eq!(f[7], "1");
            continue;
        }
        let (m, s) = want[sampler];
        assert_eq!(f[7], "3", "{l}");
        let (gm, gs): (f64, f64) = (f[8].parse().unwrap(), f[9].parse().unwrap());
        assert!(
            (gm - m).abs() < 1e-9 && (gs - s).abs() < 1e-9,
            "{sampler}: {gm} {gs} vs {m} {s}"
        );
        seen += 1;
    }
    assert_eq!(seen, 3);
    // the Markdown table: DEER (1000 more) is the row's best, in bold, and the window columns are named
    let md = std::fs::read_to_string(out.join("table1_convergence.md")).unwrap();
    let (m, s) = want["deer"];
    assert!(md.contains(&format!("**{m:.1} ± {s:.1} (n=3)**")), "{md}");
    assert!(md.contains("deer m=250") && md.contains("deer m=500"), "{md}");
    // Table 2: 30 s of updates over 20000 steps = 1.5 ms per step; DEER's share (1.75 of 40 s)
    let t2 = std::fs::read_to_string(out.join("table2_time_per_step.md")).unwrap();
    assert!(t2.contains("| 1.500 |") && t2.contains("4.4 %"), "{t2}");
    // every figure, as a PNG
    for f in [
        "fig3_learning_curves.png",
        "fig4_ablation.png",
        "fig5_score_trace.png",
        "fig6_window_traces.png",
        "fig7_priority_histograms.png",
    ] {
        let b = std::fs::read(out.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(
            b.starts_with(b"\x89PNG") && b.len() > 10_000,
            "{f}: {} bytes",
            b.len()
        );
    }
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn report_with_nothing_usable_is_an_error() {
    let root = tmp("empty");
    let o = Command::new(env!("CARGO_BIN_EXE_deer"))
        .args([
            "report",
            root.to_str().unwrap(),
            "--out",
            root.join("r").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no run directories"));
    let o = Command::new(env!("CARGO_BIN_EXE_deer"))
        .args(["report", "/nonexistent/runs"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("no such directory"));
    std::fs::remove_dir_all(&root).unwrap();
}

/// Tables 3 and 4 on runs whose per-step returns are known: 200 episodes of 100 steps, 1000 before
/// the change at 10000, then 200 up to step 12500 and 950 after (PER), DEER 50 + seed higher after
/// the change. The expected figures are worked out here by hand from those definitions.
#[test]
fn adaptation_tables_match_a_hand_computation() {
    let root = tmp("adapt");
    let out = root.join("report");
    let per_ret = |k: usize| {
        let end = (k + 1) * 100;
        if end <= 10_000 {
            1000.0
        } else if end <= 12_500 {
            200.0
        } else {
            950.0
        }
    };
    for s in 0..3u64 {
        write_run(
            &root,
            &format!("per{s}"),
            &config("hopper-v4", "sac", "per", s, 500),
            200,
            per_ret,
        );
        let deer_ret = move |k: usize| {
            per_ret(k)
                + if (k + 1) * 100 > 10_000 {
                    50.0 + s as f64
                } else {
                    0.0
                }
        };
        write_run(
            &root,
            &format!("deer{s}"),
            &config("hopper-v4", "sac", "deer", s, 500),
            200,
            deer_ret,
        );
    }
    // one knob varied: PER with buffer-wide IS normalisation, 20 higher after the change
    for s in 0..3u64 {
        let mut c = config("hopper-v4", "sac", "per", s, 500);
        c.replay.per.is_normalisation = deer::replay::IsNormalisation::Buffer;
        let ret = move |k: usize| per_ret(k) + if (k + 1) * 100 > 10_000 { 20.0 } else { 0.0 };
        write_run(&root, &format!("perbuf{s}"), &c, 200, ret);
    }
    // the same knob on DEER, 80 higher than PER after the change
    for s in 0..3u64 {
        let mut c = config("hopper-v4", "sac", "deer", s, 500);
        c.replay.per.is_normalisation = deer::replay::IsNormalisation::Buffer;
        let ret = move |k: usize| per_ret(k) + if (k + 1) * 100 > 10_000 { 80.0 } else { 0.0 };
        write_run(&root, &format!("deerbuf{s}"), &c, 200, ret);
    }
    report(&root, &out);
    // T = 10000, E = 20000, W = 2500: before (7500, 10000] = 1000; early (10000, 12500] = 200;
    // after = (2500 x 200 + 7500 x 950) / 10000 = 762.5; final = 950; the first episode at 900 or
    // more ends at 12600, 2600 steps after the change
    let t3 = std::fs::read_to_string(out.join("table3_adaptation.csv")).unwrap();
    let per_rows: Vec<Vec<&str>> = t3
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .filter(|r: &Vec<&str>| r[4] == "per" && r[6].is_empty())
        .collect();
    assert_eq!(per_rows.len(), 3, "{t3}");
    for r in &per_rows {
        let f = |i: usize| r[i].parse::<f64>().unwrap();
        assert_eq!((f(8), f(9), f(10), f(11)), (1000.0, 200.0, 762.5, 950.0), "{r:?}");
        assert_eq!((r[12], r[13]), ("2600", "10000"), "{r:?}");
    }
    let deer1 = t3.lines().find(|l| l.contains(",deer,500,,1,")).unwrap();
    let f: Vec<f64> = deer1
        .split(',')
        .skip(8)
        .take(4)
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(f, vec![1000.0, 251.0, 813.5, 1001.0], "{deer1}");
    // the synthetic detector declares change point 10140: 140 steps after T; PER has no column value
    assert!(deer1.ends_with(",140"), "{deer1}");
    assert!(per_rows.iter().all(|r| r[14].is_empty()), "{t3}");
    let md3 = std::fs::read_to_string(out.join("table3_adaptation.md")).unwrap();
    assert!(md3.contains("| 3/3 (+140) |"), "{md3}");
    // DEER - PER seed by seed: 50, 51, 52 on both windows; every seed better
    let t4 = std::fs::read_to_string(out.join("table4_paired_differences.csv")).unwrap();
    let row: Vec<&str> = t4
        .lines()
        .find(|l| l.contains(",deer [is=batch],per [is=batch],"))
        .unwrap()
        .split(',')
        .collect();
    // the knob varies among the runs, so every label that reads it names it
    assert_eq!(
        (row[4], row[5], row[6]),
        ("deer [is=batch]", "per [is=batch]", "3"),
        "{t4}"
    );
    let v = |i: usize| row[i].parse::<f64>().unwrap();
    assert!(
        (v(7) - 51.0).abs() < 1e-9 && v(8) >= 50.0 && v(9) <= 52.0 && v(8) <= 51.0 && v(9) >= 51.0,
        "{t4}"
    );
    assert!((v(10) - 51.0).abs() < 1e-9, "{t4}");
    assert_eq!(row[13], "3");
    // the knob's variant against the same sampler at the defaults: +20 in every seed
    let var: Vec<&str> = t4
        .lines()
        .find(|l| l.contains(",per [is=buffer],per [is=batch],"))
        .expect(&t4)
        .split(',')
        .collect();
    assert_eq!((var[6], var[7], var[13]), ("3", "20", "3"), "{t4}");
    assert!(
        !t4.contains("deer [is=batch],per [is=buffer]"),
        "DEER at the defaults is not compared with a variant: {t4}"
    );
    // a DEER variant against DEER at the defaults (80 - (50 + seed): 30, 29, 28), against the
    // baseline with the same knob (80 - 20) and against the baseline as users run it (80)
    let mean_of = |a: &str, b: &str| -> f64 {
        let row: Vec<&str> = t4
            .lines()
            .find(|l| l.contains(&format!(",{a},{b},")))
            .unwrap_or_else(|| panic!("no row {a} - {b}: {t4}"))
            .split(',')
            .collect();
        assert_eq!(row[6], "3", "{row:?}");
        row[7].parse().unwrap()
    };
    assert!(
        (mean_of("deer [is=buffer]", "deer [is=batch]") - 29.0).abs() < 1e-9,
        "{t4}"
    );
    assert!(
        (mean_of("deer [is=buffer]", "per [is=buffer]") - 60.0).abs() < 1e-9,
        "{t4}"
    );
    assert!(
        (mean_of("deer [is=buffer]", "per [is=batch]") - 80.0).abs() < 1e-9,
        "{t4}"
    );
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("Table 3: adaptation") && md.contains("deer [is=batch] - per [is=batch]"),
        "{md}"
    );
    std::fs::remove_dir_all(&root).unwrap();
}

/// Recovery counts only an episode lived under the new physics. With the change at 10050, in the
/// middle of a 100-step episode, the episode running then (10000, 10100] scores the pre-change
/// 1000 on 50 old-physics steps and must not count as recovered; the first episode that starts
/// after the change and reaches 90 % of `before` ends at 12600, 2550 steps after it.
#[test]
fn the_episode_running_at_the_change_is_not_a_recovery() {
    let root = tmp("straddle");
    let out = root.join("report");
    let text = "seed = 0\ntotal_steps = 20000\n[env]\ntask = \"hopper-v4\"\napply = \"immediate\"\n\
                [[env.changes]]\nat_step = 10050\nfriction_scale = 0.5\n[agent]\nalgo = \"sac\"\n\
                [replay]\nsampler = \"uniform\"\n";
    let cfg = Config::parse(text, &[]).unwrap();
    let ret = |k: usize| match (k + 1) * 100 {
        end if end <= 10_100 => 1000.0,
        end if end <= 12_500 => 200.0,
        _ => 950.0,
    };
    write_run(&root, "uniform0", &cfg, 200, ret);
    report(&root, &out);
    let t3 = std::fs::read_to_string(out.join("table3_adaptation.csv")).unwrap();
    let row: Vec<&str> = t3.lines().nth(1).unwrap().split(',').collect();
    assert_eq!(row[8], "1000", "before: {t3}");
    assert_eq!((row[12], row[13]), ("2550", "9950"), "recovery, horizon: {t3}");
    std::fs::remove_dir_all(&root).unwrap();
}

/// Runs that differ in anything that can change their results are never one group: not in
/// `agent.hidden` (the same seed was dropped as "the same experiment"), not in `replay.per.alpha`
/// (other seeds were averaged in as seeds); a setting the sampler does not read (a uniform run's
/// alpha) or that cannot change a run (how often it logs) does not split a group.
#[test]
fn runs_of_different_experiments_are_never_merged() {
    let root = tmp("experiments");
    let with = |sampler: &str, seed: u64, sets: &[&str]| {
        let base = config("hopper-v4", "sac", sampler, seed, 500);
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Config::parse(&base.to_toml(), &sets).unwrap()
    };
    let runs = [
        ("per-s0", with("per", 0, &[])),
        ("per-s1-log", with("per", 1, &["train.log_every=10"])),
        ("per-s0-hidden", with("per", 0, &["agent.hidden=[64, 64]"])),
        ("per-s1-alpha", with("per", 1, &["replay.per.alpha=0.4"])),
        ("uniform-s0-alpha", with("uniform", 0, &["replay.per.alpha=0.4"])),
        ("uniform-s1", with("uniform", 1, &[])),
    ];
    for (name, cfg) in &runs {
        write_run(&root, name, cfg, 40, |k| k as f64);
    }
    let out = root.join("report");
    let j = report(&root, &out);
    assert_eq!(j["skipped"].as_array().unwrap().len(), 0, "{j}");
    assert_eq!(
        (j["runs"].as_u64(), j["groups"].as_u64()),
        (Some(6), Some(4)),
        "{j}"
    );
    let t1 = std::fs::read_to_string(out.join("table1_convergence.md")).unwrap();
    // alpha differs among the PER runs, so each PER label names its own
    assert!(t1.contains("| per [alpha=0.6;agent.hidden=[64,64]] |"), "{t1}");
    assert!(t1.contains("| per [alpha=0.4] |"), "{t1}");
    assert!(
        !t1.contains("uniform ["),
        "a uniform run's alpha split its group: {t1}"
    );
    assert_eq!(
        (t1.matches("(n=2)").count(), t1.matches("(n=1)").count()),
        (2, 2),
        "{t1}"
    );
    std::fs::remove_dir_all(&root).unwrap();
}

/// A figure with more series than fit a legend inside the plot (a grid's 20-odd settings) draws
/// the legend in a panel of its own beside the plot; with few series the legend stays inside.
#[test]
fn many_series_get_their_legend_beside_the_plot() {
    let size_and_right_half = |settings: usize| {
        let root = tmp(&format!("legend-{settings}"));
        for k in 0..settings {
            let base = config("hopper-v4", "sac", "per", 0, 500);
            let alpha = format!("replay.per.alpha={}", 0.1 + 0.05 * k as f64);
            // no change: Fig. 3 has one panel (a change adds one zoomed on the steps after it)
            let cfg = Config::parse(&base.to_toml(), &[alpha, "env.changes=[]".into()]).unwrap();
            write_run(&root, &format!("per-{k}"), &cfg, 40, |e| (e * (k + 1)) as f64);
        }
        let out = root.join("report");
        report(&root, &out);
        let file = std::fs::File::open(out.join("fig3_learning_curves.png")).unwrap();
        let mut r = png::Decoder::new(std::io::BufReader::new(file))
            .read_info()
            .unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        let (w, h, ch) = (
            info.width as usize,
            info.height as usize,
            info.color_type.samples(),
        );
        let inked = (0..h)
            .flat_map(|y| (w / 2..w).map(move |x| (y * w + x) * ch))
            .any(|i| buf[i..i + 3] != [255, 255, 255]);
        std::fs::remove_dir_all(&root).unwrap();
        (w, h, inked)
    };
    // one panel; with 9 series a second panel, the legend, is drawn beside it
    assert_eq!(size_and_right_half(9), (1280, 420, true));
    let (w, h, _) = size_and_right_half(8);
    assert_eq!((w, h), (640, 420));
}

/// Table 4's paired statistics: per seed s, PER's return after the change is 500 + 1000 s and
/// DEER's 100 + s above it, so the seeds differ by thousands but the pairs by 100-107. Paired by
/// seed, the exact sign-flip p is 2 / 2^8 and Student's t interval is the mean +- 2.365 sd / sqrt(8)
/// (t(0.975, 7) = 2.365, NIST/SEMATECH's table); computed on unpaired values both would be
/// hundreds of times wider. DEER's seed 3, which no other arm has, is in no pair. The mechanism
/// control, 10 below or above DEER in alternate pairs, has p = 1; with `--holm per,deer-flat` the
/// family of those two rows is Holm-adjusted.
#[test]
fn paired_statistics_pair_by_seed_and_holm_adjusts_the_family() {
    let root = tmp("paired");
    let out = root.join("report");
    let after = |base: f64| move |k: usize| if (k + 1) * 100 > 10_000 { base } else { 1000.0 };
    // seeds 0-8 but 3, which only DEER has (then at 1e6): pairing by position would mismatch
    let paired_seeds = [0u64, 1, 2, 4, 5, 6, 7, 8];
    for (i, s) in paired_seeds.into_iter().enumerate() {
        let per = 500.0 + 1000.0 * s as f64;
        let deer_v = per + 100.0 + s as f64;
        let flat = deer_v + if i % 2 == 0 { -10.0 } else { 10.0 };
        for (name, sampler, v) in [
            ("per", "per", per),
            ("deer", "deer", deer_v),
            ("flat", "deer-flat", flat),
        ] {
            write_run(
                &root,
                &format!("{name}{s}"),
                &config("hopper-v4", "sac", sampler, s, 500),
                200,
                after(v),
            );
        }
    }
    write_run(
        &root,
        "deer3",
        &config("hopper-v4", "sac", "deer", 3, 500),
        200,
        after(1e6),
    );
    let o = Command::new(env!("CARGO_BIN_EXE_deer"))
        .args([
            "report",
            root.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--holm",
            "per,deer-flat",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let t4 = std::fs::read_to_string(out.join("table4_paired_differences.csv")).unwrap();
    let header: Vec<&str> = t4.lines().next().unwrap().split(',').collect();
    let col = |row: &str, name: &str| -> String {
        let i = header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("no column {name}"));
        row.split(',').nth(i).unwrap().to_string()
    };
    let row = |b: &str| {
        t4.lines()
            .find(|l| l.contains(&format!(",deer,{b},")))
            .unwrap_or_else(|| panic!("no deer - {b}: {t4}"))
    };
    let (d_per, d_flat) = (row("per"), row("deer-flat"));
    let num = |r: &str, c: &str| col(r, c).parse::<f64>().unwrap();
    assert_eq!(num(d_per, "after_p"), 2.0 / 256.0, "{t4}");
    let s_mean = paired_seeds.iter().sum::<u64>() as f64 / 8.0;
    let sd = (paired_seeds
        .iter()
        .map(|&s| (s as f64 - s_mean).powi(2))
        .sum::<f64>()
        / 7.0)
        .sqrt();
    let (mean, half) = (100.0 + s_mean, 2.365 * sd / 8f64.sqrt());
    assert!((num(d_per, "after_t_lo") - (mean - half)).abs() < 0.01, "{t4}");
    assert!((num(d_per, "after_t_hi") - (mean + half)).abs() < 0.01, "{t4}");
    assert_eq!(num(d_flat, "after_p"), 1.0, "{t4}");
    // Holm over the family's two rows: 2 p for the smaller, then max(that, 1 p) for the other
    assert_eq!(num(d_per, "holm_p"), 4.0 / 256.0, "{t4}");
    assert_eq!(num(d_flat, "holm_p"), 1.0, "{t4}");
    // a row outside the family has no Holm p
    let flat_per = t4.lines().find(|l| l.contains(",deer-flat,per,")).expect(&t4);
    assert_eq!(col(flat_per, "holm_p"), "", "{t4}");
    // a pair --holm cannot name joins the family by its Table 4 label; an unknown one is refused
    let o = Command::new(env!("CARGO_BIN_EXE_deer"))
        .args(["report", root.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .args(["--holm", "per", "--pair", "deer-flat - per"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let t4 = std::fs::read_to_string(out.join("table4_paired_differences.csv")).unwrap();
    let (d_per, flat_per) = (
        t4.lines().find(|l| l.contains(",deer,per,")).expect(&t4),
        t4.lines().find(|l| l.contains(",deer-flat,per,")).expect(&t4),
    );
    // both rows have p = 2/256 (every pair's difference positive): Holm gives each 2 x 2/256
    assert_eq!(col(d_per, "holm_p").parse::<f64>().unwrap(), 4.0 / 256.0, "{t4}");
    assert_eq!(
        col(flat_per, "holm_p").parse::<f64>().unwrap(),
        4.0 / 256.0,
        "{t4}"
    );
    assert!(
        t4.lines()
            .find(|l| l.contains(",deer,deer-flat,"))
            .is_some_and(|r| col(r, "holm_p").is_empty()),
        "{t4}"
    );
    let bad = Command::new(env!("CARGO_BIN_EXE_deer"))
        .args(["report", root.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .args(["--pair", "deer - cer"])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success() && e.contains("--pair 'deer - cer'") && e.contains("deer - per"),
        "{e}"
    );
    // an unknown sampler in the family is refused, naming the choices
    let bad = Command::new(env!("CARGO_BIN_EXE_deer"))
        .args([
            "report",
            root.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--holm",
            "pre",
        ])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success() && e.contains("--holm") && e.contains("deer-flat"),
        "{e}"
    );
    std::fs::remove_dir_all(&root).unwrap();
}

/// The report lists the builds behind each group (`provenance.jsonl`) and warns when a group pools
/// runs of more than one build; a run from before provenance is named as such, not dropped.
#[test]
fn the_report_names_each_groups_builds_and_warns_when_they_mix() {
    let root = tmp("builds");
    let out = root.join("report");
    let seg = |commit: &str, id: &str| {
        format!(
            "{{\"commit\":\"{commit}\",\"dirty\":false,\"build_id\":\"{id}\",\"version\":\"0.1.0\",\"start\":\"fresh\",\"at_step\":0,\"unix_time\":1}}\n"
        )
    };
    let (a, b) = ("a".repeat(40), "b".repeat(40));
    for s in 0..2u64 {
        let per = write_run(
            &root,
            &format!("per{s}"),
            &config("hopper-v4", "sac", "per", s, 500),
            40,
            |k| k as f64,
        );
        std::fs::write(per.join("provenance.jsonl"), seg(&a, "crc32:00000001:10")).unwrap();
        let deer_run = write_run(
            &root,
            &format!("deer{s}"),
            &config("hopper-v4", "sac", "deer", s, 500),
            40,
            |k| k as f64,
        );
        // seed 1 of DEER was made by another build
        let id = if s == 0 {
            "crc32:00000001:10"
        } else {
            "crc32:00000002:10"
        };
        std::fs::write(
            deer_run.join("provenance.jsonl"),
            seg(if s == 0 { &a } else { &b }, id),
        )
        .unwrap();
    }
    write_run(
        &root,
        "uniform0",
        &config("hopper-v4", "sac", "uniform", 0, 500),
        40,
        |k| k as f64,
    );
    let o = Command::new(env!("CARGO_BIN_EXE_deer"))
        .args(["report", root.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let mixed: Vec<&str> = j["mixed_builds"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(mixed, vec!["hopper-v4 / sac / deer"], "{j}");
    assert!(
        String::from_utf8_lossy(&o.stderr)
            .contains("warning: group hopper-v4 / sac / deer pools runs of more than one build")
    );
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("| hopper-v4 / sac | per | 2 | aaaaaaaaaa (crc32:00000001:10): 2 |"),
        "{md}"
    );
    assert!(
        md.contains("bbbbbbbbbb (crc32:00000002:10): 1 **mixed builds**"),
        "{md}"
    );
    assert!(
        md.contains("| uniform | 1 | not recorded (a run from before provenance): 1 |"),
        "{md}"
    );
    std::fs::remove_dir_all(&root).unwrap();
}

/// A run directory from before deer logged importance weights (its metrics.csv lacks the is_*
/// columns) still reports, and Fig. 8 names it as left out instead of averaging silently without it.
#[test]
fn a_run_without_importance_weights_is_named_as_left_out_of_fig_8() {
    use deer::csvio::Row;
    let root = tmp("left-out");
    let header = deer::train::rows::MetricsRow::header();
    let cols: Vec<&str> = header.split(',').collect();
    let row = |step: u64, keep: &dyn Fn(&str) -> bool| -> String {
        cols.iter()
            .filter(|c| keep(c))
            .map(|&c| match c {
                "global_step" => step.to_string(),
                "env_steps_per_s" | "grad_steps_per_s" | "is_ess" => "100".into(),
                c if c.starts_with("is_") => "0.5".into(),
                _ => String::new(),
            })
            .collect::<Vec<_>>()
            .join(",")
    };
    let mut dirs = Vec::new();
    for seed in [0, 1] {
        let cfg = config("hopper-v4", "sac", "per", seed, 1000);
        let dir = write_run(&root, &format!("per-s{seed}"), &cfg, 40, |k| k as f64);
        // seed 1 has the old layout: no is_* columns
        let keep = |c: &str| seed == 0 || !c.starts_with("is_");
        let mut m = cols
            .iter()
            .filter(|c| keep(c))
            .copied()
            .collect::<Vec<_>>()
            .join(",")
            + "\n";
        for step in (1000..=20000).step_by(1000) {
            m.push_str(&(row(step, &keep) + "\n"));
        }
        std::fs::write(dir.join("metrics.csv"), m).unwrap();
        dirs.push(dir);
    }
    let j = report(&root, &root.join("out"));
    assert_eq!(j["runs"], 2, "{j}");
    let figures: Vec<String> = serde_json::from_value(j["figures"].clone()).unwrap();
    assert!(figures.iter().any(|f| f == "fig8_is_weights.png"), "{j}");
    let left: Vec<String> = serde_json::from_value(j["left_out"].clone()).unwrap();
    assert_eq!(left.len(), 1, "{left:?}");
    assert!(left[0].contains(&dirs[1].display().to_string()), "{left:?}");
    let md = std::fs::read_to_string(root.join("out/report.md")).unwrap();
    assert!(
        md.contains("## Left out of a figure") && md.contains("per-s1"),
        "{md}"
    );
}

/// The run directories an older build wrote still report: the study's kept records
/// (docs/results/runs, written by the frozen build of its stage, 89f75ff, whose summaries lack the
/// seed and settings and whose provenance lines lack the format version, both added since) are read
/// by today's `deer report`, every run used and none skipped.
#[test]
fn the_committed_run_records_of_an_older_build_still_report() {
    let kept = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/results/runs");
    let runs = walk_runs(&kept);
    assert!(!runs.is_empty(), "no kept run records under {}", kept.display());
    let j = report(&kept, &tmp("kept-records").join("out"));
    assert_eq!(j["runs"].as_u64(), Some(runs.len() as u64), "{j}");
    assert_eq!(j["skipped"].as_array().map(Vec::len), Some(0), "{j}");
}

/// Every run directory (one holding config.toml and summary.json) under `root`.
fn walk_runs(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut todo = vec![root.to_path_buf()];
    while let Some(d) = todo.pop() {
        if d.join("config.toml").is_file() && d.join("summary.json").is_file() {
            out.push(d);
            continue;
        }
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            if e.path().is_dir() {
                todo.push(e.path());
            }
        }
    }
    out
}

/// `deer family` over one report is that report's own family: the committed stage 1 report
/// (docs/results/halfcheetah-mechanism, made with `--holm per,deer-flat`) gives its three
/// hypotheses back with the Holm p its Table 4 printed, read by column name from its CSV.
#[test]
fn a_family_of_one_report_keeps_that_reports_holm_p() {
    let stage1 = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/results/halfcheetah-mechanism");
    let out = tmp("family").join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_deer"))
        .arg("family")
        .arg(&stage1)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut r = csv::Reader::from_path(out.join("family.csv")).unwrap();
    let h = r.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    let rows: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 3, "H1-H3");
    for row in &rows {
        let own: f64 = row[col("report_holm_p")].parse().unwrap();
        let fam: f64 = row[col("family_holm_p")].parse().unwrap();
        assert!((own - fam).abs() < 1e-12, "{own} vs {fam}");
        assert!(row[col("sampler")].starts_with("deer"), "{row:?}");
    }
    assert!(
        std::fs::read_to_string(out.join("family.md"))
            .unwrap()
            .contains("family of 3")
    );
}
