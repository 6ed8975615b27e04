//! Videos: a frame of each task from a known state against MuJoCo's own Python renderer
//! (`mujoco.Renderer`, the camera built by Gymnasium's rules and the v4 env's camera config), the
//! video's frames (their count, that they move, that a physics change shows in them), and bad
//! `deer eval --video` input. The renderer needs an EGL context (Mesa's llvmpipe on CI): without one
//! these tests skip, unless `DEER_REQUIRE_RENDER=1` (as in .ci/run) makes that a failure.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{run, tmp, train};
use deer::env::render::Renderer;
use deer::env::{Env, PhysicsScale, Task};
use deer::rng::Rng;

fn python() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(".deps/venv/bin/python")
}

/// A renderer, or None (with a note) where no EGL context can be made and none is required.
fn renderer(task: Task, w: usize, h: usize, track: bool) -> Option<Renderer> {
    match Renderer::new(task, w, h, track) {
        Ok(r) => Some(r),
        Err(e) if std::env::var("DEER_REQUIRE_RENDER").is_err() => {
            eprintln!("skipped: {e:#}");
            None
        }
        Err(e) => panic!("DEER_REQUIRE_RENDER is set but: {e:#}"),
    }
}

/// A tiny IDP SAC run of `total_steps` steps under `d/runs`; its run directory.
fn tiny_idp_run(d: &Path, total_steps: u64) -> String {
    let cfg = d.join("c.toml");
    std::fs::write(
        &cfg,
        format!(
            "total_steps = {total_steps}\n[env]\ntask = \"inverted-double-pendulum-v4\"\n[agent]\n\
             hidden = [16, 16]\nbatch_size = 16\n[replay]\ncapacity = 1000\n[train]\nlearning_starts = 100\n\
             device = \"cpu\"\n"
        ),
    )
    .unwrap();
    train(&cfg, &d.join("runs"), &[])["run_dir"]
        .as_str()
        .unwrap()
        .to_string()
}

/// Per-pixel agreement of two RGB frames: (largest channel difference, mean difference, share of
/// channels off by more than 8).
fn compare(a: &[u8], b: &[u8]) -> (u8, f64, f64) {
    assert_eq!(a.len(), b.len());
    let d: Vec<u8> = a.iter().zip(b).map(|(x, y)| x.abs_diff(*y)).collect();
    let max = *d.iter().max().unwrap();
    let mean = d.iter().map(|&x| x as f64).sum::<f64>() / d.len() as f64;
    let off = d.iter().filter(|&&x| x > 8).count() as f64 / d.len() as f64;
    (max, mean, off)
}

/// Each task after a reset and 20 steps of a fixed action, rendered by deer and by MuJoCo's Python
/// renderer from Gymnasium's camera (fixed and tracking): at most 0.1 % of the channels more than 8
/// levels apart and a mean difference under 0.5 level (both llvmpipe here: Ant and IDP come out
/// identical, HalfCheetah and Hopper a few edge pixels apart).
#[test]
fn a_frame_of_each_task_matches_mujocos_python_renderer() {
    let d = tmp("frames");
    for (i, task) in Task::ALL.iter().enumerate() {
        for track in [false, true] {
            let (w, h) = (160 + 16 * i, 120);
            let Some(mut r) = renderer(*task, w, h, track) else {
                return;
            };
            let mut env = Env::new(*task).unwrap();
            env.reset(&mut Rng::new(3, i as u64));
            let a: Vec<f64> = env.action_bounds().iter().map(|b| 0.3 * b[1]).collect();
            for _ in 0..20 {
                env.step(&a).unwrap();
            }
            let ours = r.frame(&mut env).unwrap();
            let state = d.join(format!("{}.csv", task.name()));
            let x: Vec<String> = env
                .qpos()
                .iter()
                .chain(env.qvel())
                .map(|v| format!("{v:.17e}"))
                .collect();
            std::fs::write(&state, x.join(",")).unwrap();
            let out = d.join(format!("{}.rgb", task.name()));
            let xml = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join(".deps/assets")
                .join(task.spec().xml);
            let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/reference/render_frame.py");
            let o = Command::new(python())
                .arg(&script)
                .arg(&xml)
                .args([w.to_string(), h.to_string(), (track as u8).to_string()])
                .arg(&state)
                .arg(&out)
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            let want = std::fs::read(&out).unwrap();
            let (max, mean, off) = compare(&ours, &want);
            eprintln!(
                "{} track={track}: max {max}, mean {mean:.4}, off by > 8: {off:.5}",
                task.name()
            );
            assert!(
                mean < 0.5 && off < 1e-3,
                "{} track={track}: mean {mean}, share off {off}",
                task.name()
            );
            // the frame shows something: not one colour
            assert!(ours.chunks(3).any(|p| p != &ours[..3]));
        }
    }
}

/// Frames of one deterministic episode under `scale` (every step), straight from the renderer.
fn episode_frames(r: &mut Renderer, task: Task, scale: PhysicsScale, steps: usize) -> Vec<Vec<u8>> {
    let mut env = Env::new(task).unwrap();
    let mut rng = Rng::new(1, 1);
    env.reset(&mut rng);
    env.set_physics(scale);
    let mut frames = Vec::new();
    for k in 0..steps {
        // a swinging push: the pendulum moves, and heavier damping moves it less
        let a = [if (k / 10) % 2 == 0 { 0.5 } else { -0.5 }];
        env.step(&a).unwrap();
        frames.push(r.frame(&mut env).unwrap());
    }
    frames
}

/// A video through `deer eval --video`: as many frames as the episodes' steps (or one per stride),
/// frames that change, and a physics change that shows as another trajectory in the frames.
#[test]
fn a_video_has_a_frame_per_step_and_shows_the_physics_change() {
    let Some(mut r) = renderer(Task::InvertedDoublePendulum, 96, 96, false) else {
        return;
    };
    let default = episode_frames(&mut r, Task::InvertedDoublePendulum, PhysicsScale::DEFAULT, 40);
    let damped = PhysicsScale {
        friction: 1.0,
        damping: 30.0,
    };
    let heavy = episode_frames(&mut r, Task::InvertedDoublePendulum, damped, 40);
    assert!(
        default.windows(2).any(|w| w[0] != w[1]),
        "the frames never change"
    );
    let n = default.len().min(heavy.len());
    let apart = (0..n)
        .filter(|&k| compare(&default[k], &heavy[k]).1 > 0.5)
        .count();
    assert!(
        apart > n / 2,
        "damping x30 looks like the default physics in {} of {n} frames",
        n - apart
    );

    // the CLI: a run's policy, one episode, every step and every third step
    let d = tmp("video");
    let runs = tiny_idp_run(&d, 300);
    for (stride, name) in [(1, "v.png"), (3, "v.gif")] {
        let video = d.join(name);
        let o = run(&[
            "eval",
            &runs,
            "--episodes",
            "2",
            "--video",
            video.to_str().unwrap(),
            "--width",
            "64",
            "--height",
            "48",
            "--stride",
            &stride.to_string(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let lengths: Vec<usize> = j["per_episode"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["length"].as_u64().unwrap() as usize)
            .collect();
        let want: usize = lengths.iter().map(|l| l.div_ceil(stride)).sum();
        let (w, h, frames) = deer::video::read_frames(&video).unwrap();
        assert_eq!((w, h, frames.len()), (64, 48, want), "{name}: {lengths:?}");
        assert_eq!(j["video"]["frames"].as_u64(), Some(want as u64));
        assert!(
            frames.windows(2).any(|f| f[0] != f[1]),
            "{name}: every frame the same"
        );
        // real time by default: IDP's 1 / (5 x 0.01 s) = 20 fps, over the stride
        assert_eq!(j["video"]["fps"].as_f64(), Some(20.0 / stride as f64));
    }
}

/// Bad `--video` input: a clear error before any episode runs, and no file left behind.
#[test]
fn bad_video_requests_are_refused_and_leave_no_file() {
    let d = tmp("badvideo");
    let runs = tiny_idp_run(&d, 200);
    let bad = |args: &[&str], what: &str| {
        let o = run(&[&["eval", runs.as_str(), "--episodes", "1"], args].concat());
        let e = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(
            !o.status.success() && e.contains(what) && !e.contains("panicked"),
            "{args:?}: {e}"
        );
    };
    let missing = d.join("no/such/folder/v.png");
    bad(&["--video", missing.to_str().unwrap()], "no such folder");
    bad(
        &["--video", d.join("v.png").to_str().unwrap(), "--width", "0"],
        "1-8192",
    );
    bad(
        &["--video", d.join("v.mp4").to_str().unwrap()],
        "unknown extension .mp4",
    );
    bad(
        &["--video", d.join("v").to_str().unwrap()],
        "unknown extension (none)",
    );
    let left: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .collect();
    assert!(
        left.iter()
            .all(|n| n != "v.png" && n != "v.mp4" && !n.to_string_lossy().ends_with(".tmp")),
        "{left:?}"
    );
}

/// `train.eval_video = true`: each evaluation's first episode is an animated GIF in TensorBoard
/// under `videos`, read back by TensorBoard's own event reader; off by default.
#[test]
fn evaluations_put_a_clip_into_tensorboard_when_asked() {
    if renderer(Task::InvertedDoublePendulum, 8, 8, false).is_none() {
        return;
    }
    let d = tmp("tb");
    let cfg = d.join("c.toml");
    std::fs::write(
        &cfg,
        "total_steps = 400\n[env]\ntask = \"inverted-double-pendulum-v4\"\n[agent]\nhidden = [16, 16]\n\
         batch_size = 16\n[replay]\ncapacity = 1000\n[train]\nlearning_starts = 100\ndevice = \"cpu\"\n\
         eval_every = 200\neval_episodes = 2\n",
    )
    .unwrap();
    let tb = |set: &str| -> serde_json::Value {
        let j = train(&cfg, &d.join(set.replace(['=', '.'], "_")), &[set]);
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/reference/tb_scalars.py");
        let o = Command::new(python())
            .arg(script)
            .arg(j["run_dir"].as_str().unwrap())
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let on = tb("train.eval_video=true");
    let clips = on["image:videos"].as_array().expect("a videos image tag");
    assert_eq!(clips.len(), 2, "{on}");
    for c in clips {
        assert_eq!(
            (c[1].as_u64(), c[2].as_u64(), c[3].as_str()),
            (Some(240), Some(240), Some("GIF89a")),
            "{c}"
        );
        assert!(c[4].as_u64().unwrap() >= 2, "{c}");
    }
    // the evaluation returns are the same with and without the clip (rendering changes nothing)
    let off = tb("train.eval_video=false");
    assert!(off.get("image:videos").is_none());
    assert_eq!(on["eval/episodic_return"], off["eval/episodic_return"]);
}
