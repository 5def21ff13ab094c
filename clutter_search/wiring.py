"""Composition: the one place that builds an episode from its parts and runs it.

``clutter-search simulate``, ``run``, ``demo`` and ``evaluate``, the episode
benchmark and the end-to-end tests all come through :func:`run_spec`, so they
run exactly the same loop with the same wiring. It is the composition layer:
with ``cli`` and ``evaluation`` the only code that imports the core, the
simulator (``clutter_search.sim``), ``hardware`` and ``planners`` together
(tests/test_layers.py keeps it so).

What it builds, in order: the simulated world (when a device is simulated),
the camera and the arm, the run directory and its log, the perception cycle
(recogniser over the object database), the grid mapper, and the ground-truth
scorer (only with the simulated camera). The planner is looked up by name and
passed to the loop as a plain function.
"""

from __future__ import annotations

import functools
import logging
import os
from contextlib import ExitStack
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import hardware
from clutter_search.episode_log import Episode, EpisodeLog, make_run_dir, new_run_id
from clutter_search.episode_resume import (
    Resumed,
    check_same_episode,
    continue_fault_counts,
    read_for_resume,
    repair_torn_line,
    replay,
    restore,
)
from clutter_search.fault_injection import InjectSpec, never_fired, wrap_devices
from clutter_search.frame_check import FrameCheckConfig, check_for
from clutter_search.interfaces import Arm, ShelfGeometry, StereoCamera
from clutter_search.objectdb import ObjectDB, ObjectDBError, db_digest, default_db_path, is_shipped_db, load_db
from clutter_search.contour_recognition import ContourRecognizer, contour_models
from clutter_search.perception_cycle import PerceptionCycle, build_recognizer
from clutter_search.search import EpisodeResult, SearchConfig, run_episode
from clutter_search.search_state import GridMapper

logger = logging.getLogger(__name__)

#: Image sizes of ``--resolution``; focal length scales with the width.
RESOLUTIONS: dict[str, tuple[int, int]] = {"full": (1024, 768), "half": (512, 384)}

#: Arms that need a simulated world: the simulated UR5e and the teleporting one.
SIM_ARMS = ("sim", "teleport")
ARM_SPECS = f"{' | '.join(SIM_ARMS)} | {hardware.ARM_SPECS}"
CAMERA_SPECS = f"sim | {hardware.CAMERA_SPECS}"


@dataclass(frozen=True)
class EpisodeSpec:
    """What to run: devices, scene, planner, settings. Simulation by default."""

    #: A ``sim.SceneSpec``; needed when the camera or the arm is simulated.
    scene: Any = None
    #: A ``planners.PLANNERS`` name.
    planner: str = "closest-first"
    #: The loop's settings.
    config: SearchConfig = SearchConfig()
    #: ``sim`` (the simulated Bumblebee2 in the scene), ``bumblebee2`` or ``replay:DIR``.
    camera: str = "sim"
    #: ``sim`` (simulated UR5e), ``teleport`` (objects moved directly, no motion), ``ur:HOST`` or ``dry-run``.
    arm: str = "sim"
    #: Simulated camera: a RESOLUTIONS key.
    resolution: str = "full"
    #: Simulated camera: sensor noise on the renders (seeded), so the k frames of a step differ.
    noise: bool = True
    #: Simulated camera: real-camera effects, ``none``, ``all`` or names (``sim.camera_effects.CameraEffects.parse``).
    camera_effects: str = "none"
    #: Object database (None: the shipped one or CLUTTER_SEARCH_DB).
    db_path: str | os.PathLike[str] | None = None
    #: Recogniser feature name (None: the recogniser's default).
    feature: str | None = None
    #: Real camera: 4x4 float64 rectified left camera -> shelf (None: the simulated rig's mounting, warned;
    #: refused for ``bumblebee2`` and with a ``ur:`` arm).
    cam2shelf: np.ndarray | None = None
    #: The arm's settings: URArmConfig for ``ur:``/``dry-run``, SimArmConfig for ``sim`` (None: defaults, which
    #: are placeholders a ``ur:`` arm refuses, see hardware.readiness).
    arm_config: Any = None
    #: ``bumblebee2``: a BB2CaptureConfig (calibration file, Bayer tile); None is refused (no calibration).
    camera_config: Any = None
    #: ``--step``: called with a description of each next motion; False ends the episode (ConfirmingArm).
    confirm: Callable[[str], bool] | None = None
    #: ``--inject``: faults of the simulated devices (``fault_injection``); refused with a real arm or camera.
    inject: tuple[InjectSpec, ...] = ()
    #: What the loop accepts as a usable frame, from any camera.
    frame_check: FrameCheckConfig = FrameCheckConfig()
    #: ``--viewer``: ``rerun`` (spawn the viewer) or ``rerun:FILE.rrd`` (``clutter_search.viewer``); None: no view.
    viewer: str | None = None
    #: told one line after each step (the CLI's live progress line on a terminal); None: quiet.
    progress: Callable[[str], None] | None = None
    #: ``--learn-unknown``: each unknown thing the loop clears is added to the episode's database (``db_path``,
    #: never the shipped one: :func:`learning_db_path`) as a provisional ``unknown_<n>`` (``discovery``).
    learn_unknown: bool = False

    @property
    def needs_world(self) -> bool:
        return self.camera == "sim" or self.arm in SIM_ARMS


def check_choice(kind: str, value: str | None, valid: list[str] | tuple[str, ...]) -> None:
    """ValueError listing the valid names when ``value`` is not one of them."""
    if value is not None and value not in valid:
        raise ValueError(f"unknown {kind} {value!r}; valid: {', '.join(valid)}")


def check_real_devices(spec: EpisodeSpec) -> None:
    """ValueError listing every placeholder a real device of ``spec`` would run with (hardware.readiness).

    Called before any device is built, so a refused episode sends nothing to a robot. Fault injection
    with a real device is refused too.
    """
    from hardware import readiness

    real_arm = spec.arm.startswith("ur:")
    if spec.inject and (real_arm or spec.camera == "bumblebee2"):
        raise ValueError(f"--inject is for simulated devices only, not arm {spec.arm!r} / camera {spec.camera!r}")
    gaps = []
    if real_arm:
        gaps += readiness.ur_arm_gaps(spec.arm_config)
    if spec.camera == "bumblebee2":
        gaps += readiness.bumblebee2_gaps(spec.camera_config)
    if spec.camera != "sim" and spec.cam2shelf is None and (real_arm or spec.camera == "bumblebee2"):
        gaps.append(readiness.NO_CAM2SHELF)
    if gaps:
        raise ValueError("refusing to run real devices with placeholder settings:\n  - " + "\n  - ".join(gaps))


def make_arm(spec: str, *, world: Any = None, config: Any = None) -> Arm:
    """An Arm for ``spec`` (ARM_SPECS); the simulated ones act in ``world``.

    ``sim`` without a world gets a pybullet DIRECT client of its own (an empty
    scene, enough for ``arm check sim``). config: SimArmConfig for ``sim``,
    URArmConfig for ``ur:``/``dry-run``.
    """
    if spec == "sim":
        from clutter_search.sim.arm import SimArm

        if world is not None:
            return SimArm.in_world(world, config)
        import pybullet as p

        return SimArm(p.connect(p.DIRECT), np.eye(4), config)
    if spec == "teleport":
        from clutter_search.sim.teleport import TeleportArm

        if world is None:
            raise ValueError("arm spec 'teleport': needs a simulated scene")
        return TeleportArm(world)
    if spec.startswith("ur:") or spec == "dry-run":
        return hardware.make_arm(spec, config=config)
    raise ValueError(f"arm spec {spec!r}: expected {ARM_SPECS}")


def make_camera(spec: str, *, world: Any = None, config: Any = None) -> StereoCamera:
    """A StereoCamera for ``spec`` (CAMERA_SPECS); ``sim`` is the world's camera."""
    if spec == "sim":
        if world is None:
            raise ValueError("camera spec 'sim': needs a simulated scene")
        return world.camera
    if spec == "bumblebee2" or spec.startswith("replay:"):
        return hardware.make_camera(spec, config=config)
    raise ValueError(f"camera spec {spec!r}: expected {CAMERA_SPECS}")


def _close_at_exit(stack: ExitStack, device: Any) -> None:
    close = getattr(device, "close", None)
    if close is not None:
        stack.callback(close)


def _confirming(arm: Arm, confirm: Callable[[str], bool], mapper: GridMapper, log: EpisodeLog) -> Arm:
    """``--step``: arm asking confirm before each motion, the motion drawn on the latest top view."""
    import cv2

    from clutter_search.confirming_arm import ConfirmingArm

    def picture(number: int, label: str, path_shelf: np.ndarray) -> str | None:
        drawn = mapper.picture(f"motion {label}", [], path_shelf)  # the map of the step the motion belongs to
        if drawn is None:
            return None
        folder = log.run_dir / "images"
        folder.mkdir(exist_ok=True)
        path = folder / f"motion{number:03d}.png"
        if not cv2.imwrite(str(path), drawn):
            raise OSError(f"{path}: could not write image")
        return str(path)

    return ConfirmingArm(arm, confirm, getattr(getattr(arm, "config", None), "shelf2base", None), picture=picture)


def _cam2shelf(spec: EpisodeSpec, world: Any) -> np.ndarray:
    if spec.camera == "sim":
        return world.cam2shelf
    if spec.cam2shelf is not None:
        return np.asarray(spec.cam2shelf, dtype=np.float64)
    from clutter_search.sim.camera import Bumblebee2Config

    logger.warning("no cam2shelf given: assuming the simulated rig's camera mounting")
    return Bumblebee2Config().left2shelf()


def run_spec(
    spec: EpisodeSpec,
    out_dir: str | os.PathLike[str] = "runs",
    *,
    run_id: str | None = None,
    db: ObjectDB | None = None,
    recognizer: Any = None,
    resume: str | os.PathLike[str] | None = None,
) -> tuple[EpisodeResult, Path]:
    """Build the episode ``spec`` describes, run it, return (result, run directory).

    db, recognizer: prebuilt ones to reuse across episodes (benchmarks,
    evaluation workers); None builds them from ``spec.db_path`` / ``spec.feature``.
    resume: the run directory (or log) of an interrupted episode of this spec, to go on with in its own log
    (``episode_resume``; out_dir and run_id are then unused); a ResumeError (a ValueError) names what forbids it.
    Bad names (planner, target, resolution, device) raise ValueError listing the valid ones, and so do
    placeholder settings of real devices (:func:`check_real_devices`).
    """
    from planners import PLANNERS
    from planners.explain import explain

    check_real_devices(spec)
    if spec.viewer is not None:
        from clutter_search.viewer import check_viewer_spec

        check_viewer_spec(spec.viewer)
    check_choice("planner", spec.planner, sorted(PLANNERS))
    check_choice("resolution", spec.resolution, list(RESOLUTIONS))
    if spec.needs_world:
        from clutter_search.sim.camera_effects import CameraEffects

        CameraEffects.parse(spec.camera_effects)  # a bad name is refused before anything is built
    if db is None:
        db = load_db(spec.db_path if spec.db_path is not None else default_db_path())
    if spec.learn_unknown:
        learning_db_path(db.path)
    check_choice("target", spec.config.target, list(db.names))
    if spec.needs_world and spec.scene is None:
        raise ValueError(f"camera {spec.camera!r} / arm {spec.arm!r}: simulated devices need a scene")
    from clutter_search.sim.scene_file import scene_record

    # the start record, less what the devices tell (image size, shelf, cam2shelf)
    start = dict(config=spec.config, scene=scene_record(spec.scene),
                 seed=spec.scene.seed if spec.scene is not None else None, db_digest=db_digest(db),
                 planner=spec.planner, camera=spec.camera, arm=spec.arm, resolution=spec.resolution,
                 noise=spec.noise, known_names=list(db.names), object_db=str(db.path),
                 frame_check=spec.frame_check, inject=[str(s) for s in spec.inject])
    if spec.camera_effects != "none":  # only then: the start records of the ideal camera stay as they were
        start["camera_effects"] = spec.camera_effects
    if spec.learn_unknown:  # as camera_effects: only when set
        start["learn_unknown"] = True
    episode = None
    if resume is not None:  # refused before anything is built when the log or the settings forbid it
        episode = read_for_resume(resume)
        check_same_episode(episode, {**start, "object_db_digest": start["db_digest"],
                                     "learn_unknown": spec.learn_unknown})
    if recognizer is None:
        recognizer = build_recognizer(db, spec.feature)
    models = contour_models(db)  # the texture-less entries, found by their outlines (read before any log)
    with ExitStack() as stack:
        world = None
        if spec.needs_world:
            from clutter_search.sim import Bumblebee2Config, SimWorld
            from clutter_search.sim.camera_effects import CameraEffects

            camera_config = Bumblebee2Config(effects=CameraEffects.parse(spec.camera_effects))
            camera_config = camera_config.at_resolution(*RESOLUTIONS[spec.resolution])
            world = stack.enter_context(SimWorld(spec.scene, camera_config=camera_config, noise=spec.noise))
        camera = make_camera(spec.camera, world=world, config=spec.camera_config)
        if spec.camera != "sim":  # the world closes its own camera
            _close_at_exit(stack, camera)
        arm = make_arm(spec.arm, world=world, config=spec.arm_config)
        _close_at_exit(stack, arm)
        cam2shelf = _cam2shelf(spec, world)
        shelf = world.shelf if world is not None else ShelfGeometry()
        start.update(image_size=tuple(camera.calibration.image_size), shelf=shelf, cam2shelf=cam2shelf)
        truth = None
        if world is not None and spec.camera == "sim":
            def truth() -> list[Any]:
                return [t for t in world.ground_truth() if world.in_shelf(t.key)]
        resumed = _resume(episode, spec, start, arm, world, truth) if episode is not None else None
        camera, arm = wrap_devices(camera, arm, spec.inject)
        injected = (camera, arm)  # before --step wraps the arm again
        scene_name = spec.scene.name if spec.scene is not None else spec.camera.split(":")[0]
        if resumed is not None:
            continue_fault_counts(camera, arm, resumed)
            run_dir = episode.run_dir
        else:
            run_dir = make_run_dir(out_dir, run_id or new_run_id(scene_name, spec.arm.split(":")[0], spec.planner))
        logger.info("episode %s: scene %s, planner %s, camera %s, arm %s, log %s", run_dir.name, scene_name,
                    spec.planner, spec.camera, spec.arm, run_dir / "episode.jsonl")
        log = stack.enter_context(EpisodeLog(run_dir))
        viewer = None
        if spec.viewer is not None:
            from clutter_search.viewer import RerunViewer

            viewer = RerunViewer(spec.viewer, run_dir.name)
            stack.callback(viewer.close)
        if resumed is not None:
            log.resume(resumed.record)
        else:
            log.start(**start)
        contour = ContourRecognizer(models, shelf, cam2shelf) if models else None
        perceive = stack.enter_context(PerceptionCycle.for_camera(camera.calibration, cam2shelf, recognizer,
                                                                         shelf=shelf, contour=contour))
        mapper = GridMapper(shelf, {e.name: e.size_m for e in db})
        if spec.confirm is not None:
            arm = _confirming(arm, spec.confirm, mapper, log)
        discovery = _discovery(db, mapper, recognizer, spec.config) if spec.learn_unknown else None
        result = run_episode(camera, arm, perceive, PLANNERS[spec.planner], spec.config, log, mapper=mapper,
                             shelf=shelf, known_names=tuple(db.names), truth=truth,
                             explain=functools.partial(explain, PLANNERS[spec.planner]), viewer=viewer,
                             progress=spec.progress, check_frame=check_for(camera.calibration, spec.frame_check),
                             device_state=_device_state(spec, world), resume=resumed, discovery=discovery)
        for unfired in never_fired(*injected, spec.inject):
            logger.warning("--inject %s never fired: the episode ended after %d steps (%s) first", unfired,
                           result.steps, result.status)
    return result, run_dir


def learning_db_path(path: str | os.PathLike[str]) -> Path:
    """The database ``--learn-unknown`` writes to: the episode's own, refused (ObjectDBError) when that is the
    shipped one, which stays as shipped (a run without --db would otherwise change the checkout's or the
    installed package's file without being asked)."""
    path = Path(path)
    if is_shipped_db(path):
        raise ObjectDBError(path, "--learn-unknown", "a database of your own to add learned things to (--db PATH; "
                            "start one with `clutter-search db new PATH`, or copy object_db.xml with its models/ "
                            "folder)", got="the shipped database")
    return path


def _discovery(db: ObjectDB, mapper: GridMapper, recognizer: Any, config: SearchConfig) -> Any:
    """``--learn-unknown``: the loop's Discovery into ``db``'s file, judging texture by the recogniser's model
    features (its own extractor and parameters, so a view it would match nothing in counts as texture-less)."""
    from clutter_search.discovery import Discovery

    feature = recognizer.config.make_model_feature()

    def count_keypoints(image_bgra: np.ndarray) -> int:
        return len(recognizer.cache.get(image_bgra, feature, recognizer.config.model_params).points)

    return Discovery(learning_db_path(db.path), mapper.map, config.segment_match, count_keypoints)


def _device_state(spec: EpisodeSpec, world: Any) -> Callable[[], dict[str, Any]] | None:
    """What a resumed episode needs of the devices: the simulated camera's noise stream."""
    if spec.camera != "sim" or not spec.noise:
        return None
    return lambda: world.camera.noise_state


def _resume(episode: Episode, spec: EpisodeSpec, start: dict[str, Any], arm: Arm, world: Any,
            truth: Callable[[], list[Any]] | None) -> Resumed:
    """An interrupted episode of ``spec`` made ready to go on: checked against the start record ``start`` would
    write, its torn line dropped, its memory restored; a simulated world rebuilt by sending the logged
    commands again to the (bare) arm (checked against the logged ground truth with ``truth``), the camera's
    noise stream set where it stood."""
    check_same_episode(episode, {"image_size": start["image_size"], "cam2shelf": start["cam2shelf"]})
    dropped = repair_torn_line(episode.path) if episode.truncated else None
    resumed = restore(episode, spec.config, start["known_names"], dropped)
    if spec.arm in SIM_ARMS:
        replay(resumed, arm, truth=truth)
    else:
        resumed.record["world"] = {"rebuilt": False, "note": "the shelf as it is; perception starts afresh"}
    if _device_state(spec, world) is not None and resumed.device_state is not None:
        world.camera.noise_state = resumed.device_state
    elif _device_state(spec, world) is not None and resumed.steps:
        logger.warning("%s: no camera noise state logged; the resumed images differ from an uninterrupted run's",
                       episode.path)
    logger.info("resuming %s after step %d (%s)", episode.path, resumed.record["after_step"],
                resumed.record["interrupted"])
    return resumed
