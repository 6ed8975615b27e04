"""A frame as MuJoCo's Python renderer draws it, from the camera a Gymnasium 1.4.0 v4 env renders
with: python render_frame.py XML W H TRACK STATE.csv OUT.rgb

The camera is Gymnasium's (gymnasium/envs/mujoco/mujoco_rendering.py): MuJoCo's default camera
made free, its lookat the median geom position and its distance the model's extent in the given
state, then the env's DEFAULT_CAMERA_CONFIG (imported from the v4 module); TRACK=1 follows
trackbodyid (body 1 where the config has none or 0) with a tracking camera. STATE.csv: qpos then
qvel on one line. OUT.rgb: H rows of W RGB bytes, top row first."""
import importlib
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco
import numpy as np

xml, w, h, track, state, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4] == "1", sys.argv[5], sys.argv[6]
module = {"ant.xml": "ant_v4", "half_cheetah.xml": "half_cheetah_v4", "hopper.xml": "hopper_v4",
          "inverted_double_pendulum.xml": "inverted_double_pendulum_v4"}[os.path.basename(xml)]
config = importlib.import_module(f"gymnasium.envs.mujoco.{module}").DEFAULT_CAMERA_CONFIG

m = mujoco.MjModel.from_xml_path(xml)
m.vis.global_.offwidth, m.vis.global_.offheight = w, h
d = mujoco.MjData(m)
x = np.loadtxt(state, delimiter=",")
d.qpos[:], d.qvel[:] = x[: m.nq], x[m.nq :]
mujoco.mj_forward(m, d)

cam = mujoco.MjvCamera()
cam.type = mujoco.mjtCamera.mjCAMERA_FREE
cam.fixedcamid = -1
for i in range(3):
    cam.lookat[i] = np.median(d.geom_xpos[:, i])
cam.distance = m.stat.extent
for key, value in config.items():
    if isinstance(value, np.ndarray):
        getattr(cam, key)[:] = value
    else:
        setattr(cam, key, value)
if track:
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = config.get("trackbodyid", 0) or 1

r = mujoco.Renderer(m, h, w)
r.update_scene(d, camera=cam)
open(out, "wb").write(r.render().tobytes())
r.close()
