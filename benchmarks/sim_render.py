"""Speed of the simulated Bumblebee2 and accuracy of stereo depth on its renders.

Baseline: one bare TinyRenderer getCameraImage of the same scene at the same
size (no glossy post-process, no shadows, no conversions). Printed for
1024x768 and 512x384: the stereo capture of a new scene state (two views
rendered, glossy washout, shadows, noise), a capture of the same state again
(the camera reuses its renders: noise only, as for the 2nd and 3rd frame of
a step), a ground-truth query on the same state, world build + settle, each
in seconds and as a ratio to the baseline; then the StereoSGBM depth error
over visible object faces of the default scene (median over each face,
relative to the ground-truth depth).

    .venv/bin/python benchmarks/sim_render.py [--repeat N] [--scene NAME]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
import pybullet as p

from clutter_search.sim import Bumblebee2Config, SimWorld, scene_by_name
from clutter_search.sim.camera import gl_projection_from_K, gl_view_from_cam2world
from _timing import best_of  # noqa: E402  (benchmarks/ is on sys.path when run as a script)



def _bare_render(world: SimWorld) -> None:
    c = world.camera.config
    view = gl_view_from_cam2world(world.shelf2world @ c.left2shelf()).T.reshape(-1).tolist()
    proj = gl_projection_from_K(c.K, c.image_size, c.near_m, c.far_m).T.reshape(-1).tolist()
    p.getCameraImage(*c.image_size, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=world.client)


def _capture_new_state(world: SimWorld) -> None:
    """A capture of a state the camera has not rendered yet: one object moved by a micrometre."""
    key = world.instance_keys()[0]
    pose = world.pose_shelf(key)
    pose[0, 3] += 1e-6
    world.set_pose_shelf(key, pose)
    world.camera.capture()


def sgbm_face_errors(world: SimWorld) -> list[tuple[str, float, float]]:
    """(key, true median z, relative error of the SGBM median) per visible object."""
    cfg = world.camera.config
    frame = world.camera.capture()
    z_true, seg = world.depth_truth(), world.segmentation()
    fb = cfg.focal_px * cfg.baseline_m
    min_disp = int(fb / 1.6) // 16 * 16
    num = int(np.ceil((fb / 0.5 - min_disp) / 16)) * 16
    sgbm = cv2.StereoSGBM_create(
        minDisparity=min_disp, numDisparities=num, blockSize=5, P1=8 * 3 * 25, P2=32 * 3 * 25,
        uniquenessRatio=5, speckleWindowSize=100, speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    disp = sgbm.compute(frame.left, frame.right).astype(np.float32) / 16.0
    out = []
    for key in world.instance_keys():
        mask = cv2.erode((seg == world.body_id(key)).astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
        mask &= disp > min_disp
        if mask.sum() < 200:
            continue
        z_med = float(np.median(z_true[mask]))
        out.append((key, z_med, (float(np.median(fb / disp[mask])) - z_med) / z_med))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--scene", default="fridge-default")
    args = parser.parse_args()
    scene = scene_by_name(args.scene)
    print(f"scene {scene.name}, best of {args.repeat}")
    print(f"{'size':>9} {'bare render':>12} {'capture':>16} {'same state':>16} {'ground truth':>16} "
          f"{'build+settle':>16}")
    for size in ((1024, 768), (512, 384)):
        cfg = Bumblebee2Config().at_resolution(*size)
        t0 = time.perf_counter()
        world = SimWorld(scene, camera_config=cfg, noise=True)
        t_build = time.perf_counter() - t0
        with world:
            base = best_of(lambda: _bare_render(world), args.repeat)
            cap = best_of(lambda: _capture_new_state(world), args.repeat)
            again = best_of(world.camera.capture, args.repeat)
            gt = best_of(world.ground_truth, args.repeat)  # the state of the last capture: no render
        cells = [f"{v:6.3f} s x{v / base:4.1f}" for v in (cap, again, gt, t_build)]
        print(f"{size[0]:>4}x{size[1]:<4} {base:10.3f} s " + " ".join(f"{c:>16}" for c in cells))
    with SimWorld(scene) as world:
        print("StereoSGBM (3-way, block 5) at 1024x768, median over each visible face:")
        for key, z, err in sgbm_face_errors(world):
            print(f"  {key:<18} z = {z:.3f} m  error {100 * err:+.2f} %")


if __name__ == "__main__":
    main()
