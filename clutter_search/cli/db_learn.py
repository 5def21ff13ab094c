"""``clutter-search db learn``: teach the database an object from the camera (issue 15).

The object stands alone on the shelf floor in front of the camera. For each
view it is turned to the next angle: in simulation (``--camera sim``) the
world turns the simulated type (:class:`clutter_search.sim.turntable.SimTurntable`);
with a real camera (``bumblebee2``, or a recording ``replay:DIR``) the
operator is asked to turn it and press Enter, is shown what was captured
(a line of figures and a preview PNG) and may retake it. A refused view
(no single object, or one touching the image border) is said and retaken.
Nothing is written until every view is good; then the views, their masks
and the entry go in at once (:func:`clutter_search.objectdb.add_entry`).

The real Bumblebee2 path is untested here (no camera on this machine): the
prompting is tested with ``replay:DIR`` and scripted input, which go
through the same code.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

import cv2

from clutter_search.cli.arguments import positive_int
from clutter_search.object_learning import (
    LearnedView,
    ViewLearner,
    ViewRefused,
    angle_label,
    learned_entry_fields,
    view_angles_deg,
)
from clutter_search.objectdb import (
    MODELS_DIR,
    ModelView,
    ObjectDBError,
    ObjectEntry,
    add_entry,
    check_name,
    load_db,
    view_filename,
)
from clutter_search.stereo import StereoRectifier

#: Views learned by default, evenly spaced over a full turn (every 30 degrees).
LEARN_VIEWS = 12
#: Camera to object distance of the simulated rig, metres: at the camera's 1024x768 the object then shows
#: as much detail as build-sim's views at twice that resolution from 1.0 m.
SIM_DISTANCE_M = 0.5


class LearnAborted(Exception):
    """The operator ended learning (q, end of input); nothing was written."""


def add_learn_action(actions: argparse._SubParsersAction, common: argparse.ArgumentParser, guard: Callable) -> None:
    """Add ``learn`` to the ``db`` actions (``common`` carries --db, ``guard`` turns errors into messages)."""
    p = actions.add_parser(
        "learn", parents=[common], help="learn an object from the camera: views, masks, size and shape",
        description="Learn an object standing alone on the shelf floor in front of the camera: one view per "
        "angle, each segmented from stereo depth (floor plane by RANSAC, walls removed, the nearest blob), "
        "stored with its mask; size measured from the depth, shape guessed from the top-view outline. With "
        "bumblebee2 or replay:DIR you are asked to turn the object and press Enter, and may retake each view. "
        "Nothing is written until every view is good.")
    p.add_argument("name", help="object name: letters, digits, '_' or '-', starting with a letter")
    p.add_argument("--camera", required=True, help="sim | bumblebee2 | replay:DIR")
    p.add_argument("--views", type=positive_int, default=LEARN_VIEWS,
                   help=f"views, evenly spaced over a full turn (default: {LEARN_VIEWS})")
    p.add_argument("--shape", default="auto", choices=("auto", "box", "cylinder"),
                   help="the object's shape (default: auto, from the widths the views measure)")
    p.add_argument("--sim-type", default=None, metavar="TYPE",
                   help="--camera sim: the simulated object type to learn (default: NAME)")
    p.add_argument("--preview-dir", type=Path, default=None,
                   help="bumblebee2 / replay: folder for the preview image of each captured view "
                   "(default: a temporary folder)")
    p.set_defaults(func=guard(_cmd_learn))


def _cmd_learn(args: argparse.Namespace) -> int:
    from clutter_search.cli.db import existing_db_path

    path = existing_db_path(args)
    db = load_db(path)  # a missing or broken database is said before any camera opens
    check_name(args.name, path=path)
    if args.name in db:
        raise ObjectDBError(path, "name", "a name not yet in the database (`db rename` or `db remove` it first)",
                            got=repr(args.name))
    angles = view_angles_deg(args.views)
    try:
        views = _learn_sim(args, angles) if args.camera == "sim" else _learn_with_operator(args, angles)
    except (KeyboardInterrupt, LearnAborted) as exc:
        reason = "interrupted" if isinstance(exc, KeyboardInterrupt) else str(exc)
        print(f"clutter-search db learn: {reason}: nothing written to {path}", file=sys.stderr)
        return 130 if isinstance(exc, KeyboardInterrupt) else 1
    fields = learned_entry_fields(views, args.shape)
    folder = db.folder / MODELS_DIR / args.name
    entry = ObjectEntry(args.name, fields.shape, fields.size_m,
                        tuple(ModelView(v.angle_deg, folder / view_filename(v.angle_deg),
                                        folder / view_filename(v.angle_deg).replace("view_", "mask_", 1))
                              for v in views),
                        round(fields.distance_m, 3), fields.textureless, fields.color_bgr)
    new_db = add_entry(path, entry, [v.image_bgra for v in views], [v.mask for v in views])
    size = " x ".join(f"{s * 100:.1f}" for s in fields.size_m)
    print(f"learned {args.name}: {fields.shape}, {size} cm, {len(views)} views"
          f"{', texture-less' if fields.textureless else ''}; {len(new_db)} objects in {path}")
    return 0


def _learn_sim(args: argparse.Namespace, angles: list[float]) -> list[LearnedView]:
    """Every view of the simulated type, the world turning it; a refused view is an error (no one to retake)."""
    from clutter_search.sim.objects import ALL_TYPES
    from clutter_search.sim.turntable import SimTurntable

    type_name = args.sim_type or args.name
    if type_name not in ALL_TYPES:
        raise ObjectDBError("--sim-type", "sim type", f"one of {', '.join(sorted(ALL_TYPES))} (--sim-type TYPE "
                            "when NAME is not a simulated type)", got=repr(type_name))
    with SimTurntable(type_name, SIM_DISTANCE_M) as rig:
        learner = ViewLearner(StereoRectifier(rig.camera.calibration, source="sim"))
        views = []
        for angle in angles:
            rig.turn(angle)
            try:
                views.append(learner.learn(rig.camera.capture(), angle))
            except ViewRefused as exc:
                raise ObjectDBError("--camera sim", f"view {angle_label(angle)} deg", "a view of one whole "
                                    "object", got=str(exc)) from None
            print(f"  view {views[-1].summary()}", file=sys.stderr, flush=True)
    return views


def _learn_with_operator(args: argparse.Namespace, angles: list[float]) -> list[LearnedView]:
    from clutter_search.wiring import make_camera

    try:
        camera = make_camera(args.camera)
    except Exception as exc:  # the device's own errors vary (CameraError, ReplayError, ImportError)
        raise ObjectDBError(args.camera, "--camera", "a camera that opens (sim, bumblebee2 or replay:DIR with "
                            "calib.yml and left_/right_NNNNNN.png frames)", got=f"{type(exc).__name__}: {exc}")
    preview = args.preview_dir or Path(tempfile.mkdtemp(prefix=f"learn-{args.name}-"))
    preview.mkdir(parents=True, exist_ok=True)
    try:
        session = OperatorSession(args.name, ViewLearner(StereoRectifier(camera.calibration, source=args.camera)),
                                  camera.capture, preview)
        return [session.take(angle) for angle in angles]
    finally:
        close = getattr(camera, "close", None)
        if close is not None:
            close()


class OperatorSession:
    """Asks the operator for each view, captures, shows and lets them retake it (the learning button).

    capture: takes one stereo frame. preview_dir: where each captured view's preview PNG goes. ask/say: the
    terminal (stdin/stderr by default; tests script them).
    """

    def __init__(self, name: str, learner: ViewLearner, capture: Callable, preview_dir: Path, *,
                 stdin: TextIO | None = None, out: TextIO | None = None) -> None:
        self.name = name
        self.learner = learner
        self.capture = capture
        self.preview_dir = preview_dir
        self.stdin = stdin if stdin is not None else sys.stdin
        self.out = out if out is not None else sys.stderr

    def _ask(self, question: str) -> str:
        print(question, end=" ", file=self.out, flush=True)
        line = self.stdin.readline()
        if not line:
            raise LearnAborted("input ended before every view was taken")
        answer = line.strip().lower()
        if answer in ("q", "quit"):
            raise LearnAborted("aborted by the operator")
        return answer

    def take(self, angle_deg: float) -> LearnedView:
        """One accepted view at ``angle_deg``, retaken until it is good and the operator keeps it."""
        label = angle_label(angle_deg)
        while True:
            self._ask(f"turn {self.name} to {label} degrees and press Enter (q: abort)")
            frame = self._capture(label)
            try:
                view = self.learner.learn(frame, angle_deg)
            except ViewRefused as exc:
                print(f"view {label} deg refused: {exc}; retake it", file=self.out, flush=True)
                continue
            shown = self.preview_dir / f"{self.name}_{view_filename(angle_deg)}"
            cv2.imwrite(str(shown), view.image_bgra)
            print(f"captured view {view.summary()} (preview: {shown})", file=self.out, flush=True)
            if self._ask("keep it? [Y/n: retake]") not in ("n", "no"):
                return view

    def _capture(self, label: str):
        from hardware.replay import ReplayEnd

        try:
            return self.capture()
        except ReplayEnd as exc:
            raise LearnAborted(f"no frame left for view {label} deg ({exc})") from None
