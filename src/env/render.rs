//! Frames of an env, rendered offscreen by MuJoCo's own renderer (mujoco-rs's `MjRenderer`: an EGL
//! context, which Mesa's llvmpipe gives on a machine with no GPU and no display), from the camera
//! a Gymnasium v4 env renders with: its free camera started at the median geom position and the
//! model's extent (gymnasium/envs/mujoco/mujoco_rendering.py, `OffScreenViewer._init_camera`), then
//! the env's `DEFAULT_CAMERA_CONFIG` (`TaskSpec::camera`). Gymnasium sets `trackbodyid` on that free
//! camera, where MuJoCo ignores it; `track` follows that body with a tracking camera instead.

use anyhow::{Result, bail};
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

use super::Env;
use super::task::Task;

/// The Debian packages that give MuJoCo an offscreen OpenGL context without a display.
pub const EGL_PACKAGES: &str = "libegl1 libegl-mesa0 libgl1-mesa-dri";

/// An offscreen renderer for one task at one size.
pub struct Renderer {
    r: MjRenderer,
    task: Task,
    width: usize,
    height: usize,
    track: bool,
    /// The camera is set at the first frame, from that state (as Gymnasium's viewer is made at
    /// the first render).
    camera_set: bool,
}

impl Renderer {
    /// A `width` x `height` renderer of `task`; fails naming the packages when no EGL context can
    /// be made.
    pub fn new(task: Task, width: usize, height: usize, track: bool) -> Result<Renderer> {
        if width == 0 || height == 0 || width > 8192 || height > 8192 {
            bail!("video size {width}x{height}: width and height must be 1-8192 pixels");
        }
        let mut model = super::sim::load_model(task.spec())?;
        // as Gymnasium's MujocoEnv: the offscreen buffer is the frame's size
        // SAFETY: plain integer fields of the model's visual settings, set before any use.
        unsafe {
            model.ffi_mut().vis.global.offwidth = width as i32;
            model.ffi_mut().vis.global.offheight = height as i32;
        }
        let r = MjRenderer::builder()
            .width(width as u32)
            .height(height as u32)
            .build(&model)
            .map_err(|e| {
                anyhow::anyhow!(
                    "no offscreen OpenGL context for the video ({e}): install Debian's {EGL_PACKAGES} \
                     (scripts/setup does, as root), or run where EGL works"
                )
            })?;
        Ok(Renderer {
            r,
            task,
            width,
            height,
            track,
            camera_set: false,
        })
    }

    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// The frame of `env` as it is now: `height` rows of `width` RGB pixels, top row first.
    pub fn frame(&mut self, env: &mut Env) -> Result<Vec<u8>> {
        if env.task != self.task {
            bail!(
                "a {} renderer asked for a {} frame",
                self.task.name(),
                env.task.name()
            );
        }
        let data = env.sim_mut().data_mut();
        if !self.camera_set {
            self.r.set_camera(gymnasium_camera(self.task, data, self.track));
            self.camera_set = true;
        }
        self.r
            .sync_data(data)
            .map_err(|e| anyhow::anyhow!("updating the scene: {e}"))?;
        self.r
            .render()
            .map_err(|e| anyhow::anyhow!("rendering a frame: {e}"))?;
        Ok(self.r.rgb_flat().expect("RGB rendering is on").to_vec())
    }
}

/// Gymnasium's camera for the v4 env in `data`'s state: MuJoCo's default camera made free, looking
/// at the median geom position from the model's extent, then the env's camera config.
pub fn gymnasium_camera(task: Task, data: &MjData<Box<MjModel>>, track: bool) -> MjvCamera {
    let mut cam = MjvCamera::default();
    // SAFETY: mjv_defaultCamera writes the camera it is given.
    unsafe { mujoco_rs::mujoco_c::mjv_defaultCamera(&mut cam) };
    cam.type_ = MjtCamera::mjCAMERA_FREE as i32;
    cam.fixedcamid = -1;
    let xpos = data.geom_xpos();
    for (i, l) in cam.lookat.iter_mut().enumerate() {
        let mut v: Vec<f64> = xpos.iter().map(|p| p[i]).collect();
        *l = median(&mut v);
    }
    cam.distance = data.model().stat().extent;
    let c = task.spec().camera;
    if let Some(d) = c.distance {
        cam.distance = d;
    }
    if let Some(l) = c.lookat {
        cam.lookat = l;
    }
    if let Some(e) = c.elevation {
        cam.elevation = e;
    }
    if let Some(b) = c.trackbodyid {
        cam.trackbodyid = b;
    }
    if track {
        cam.type_ = MjtCamera::mjCAMERA_TRACKING as i32;
        cam.trackbodyid = c.trackbodyid.filter(|&b| b > 0).unwrap_or(1);
    }
    cam
}

/// numpy's median: the middle value, or the mean of the two middle ones.
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => 0.0,
        _ if n % 2 == 1 => v[n / 2],
        _ => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}
