"""The search loop's logic, on a toy shelf.

These tests use small fakes on purpose: a toy world of objects in rows (an
object is visible when nothing in front of it overlaps it in x), a fake
camera, a fake perceive (recognises visible, non-glossy, known objects), a
fake mapper (unknown segments where something visible is not recognised),
a fake arm and a closest-first planner written here. They test only the
loop: termination rules, tracking, pushes, target mode, faults, logging.
The real sim + perception wiring is tested in tests/test_search_e2e.py.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import pytest

from clutter_search.episode_log import EpisodeLog, read_episode
from clutter_search.interfaces import (
    ActionResult,
    ArmFault,
    Detection,
    Done,
    ObjectLocation,
    Observation,
    PlanObject,
    Push,
    Remove,
    SearchState,
    Segment,
    StereoFrame,
)
from clutter_search.search import SearchConfig, run_episode
from clutter_search.tracking import ObjectTracker, merge_frames

CAM2SHELF = np.eye(4)


@dataclass
class ToyObject:
    name: str
    x: float
    y: float
    half_width: float = 0.04
    glossy: bool = False  # unrecognisable until pushed once
    known: bool = True  # in the "database"


@dataclass
class ToyTruth:
    key: str
    name: str
    pose_shelf: np.ndarray
    visible_fraction: float


@dataclass
class ToyWorld:
    objects: dict[str, ToyObject]
    captures: int = 0
    removed: list[str] = field(default_factory=list)

    def visible(self, key: str) -> bool:
        me = self.objects[key]
        return not any(
            o.y < me.y and abs(o.x - me.x) < o.half_width + me.half_width
            for k, o in self.objects.items()
            if k != key
        )

    def truth(self) -> list[ToyTruth]:
        return [
            ToyTruth(k, o.name, np.array([o.x, o.y, 0.1]), 1.0 if self.visible(k) else 0.0)
            for k, o in self.objects.items()
            if o.known
        ]

    def nearest(self, point: np.ndarray, name: str | None = None) -> str | None:
        best, best_d = None, 0.05
        for k, o in self.objects.items():
            if name is not None and o.name != name:
                continue
            d = float(np.hypot(o.x - point[0], o.y - point[1]))
            if d < best_d:
                best, best_d = k, d
        return best


class ToyCamera:
    def __init__(self, world: ToyWorld, fail_after: int | None = None,
                 exc: type[BaseException] = KeyboardInterrupt):
        self.world, self.fail_after, self.exc = world, fail_after, exc
        self.calibration = None

    def capture(self) -> StereoFrame:
        self.world.captures += 1
        if self.fail_after is not None and self.world.captures > self.fail_after:
            raise self.exc()
        img = np.zeros((48, 64, 3), np.uint8)
        return StereoFrame(left=img, right=img, stamp_s=float(self.world.captures))


def make_perceive(world: ToyWorld, reverse_instances: bool = False):
    """Recognise visible, known, non-glossy objects; instances numbered per frame."""

    def perceive(frame: StereoFrame) -> Observation:
        seen = [(k, o) for k, o in world.objects.items() if o.known and not o.glossy and world.visible(k)]
        seen.sort(key=lambda ko: ko[1].x, reverse=reverse_instances)
        counters: dict[str, int] = {}
        locations = []
        for _, o in seen:
            inst = counters.get(o.name, 0)
            counters[o.name] = inst + 1
            det = Detection(o.name, inst, 0.0, 40, np.zeros((4, 2)), (10.0, 10.0))
            p = np.array([o.x, o.y - 0.02, 0.1])
            locations.append(ObjectLocation(det, p.copy(), p, blocked=False))
        return Observation(depth=None, locations=locations, cam2shelf=CAM2SHELF, timings_s={"recognise_s": 0.001})

    return perceive


class ToyMapper:
    """Unknown segments where a visible object is not recognised; ids by x order."""

    def __init__(self, world: ToyWorld):
        self.world = world
        self.frames = 0

    def reset(self) -> None:
        self.frames = 0

    def add(self, observation: Observation) -> None:
        self.frames += 1

    def state(self, locations, target):
        objects = tuple(
            PlanObject(loc.key, loc.detection.object_name, float(loc.point_shelf[1]), 5.0) for loc in locations
        )
        segs = []
        unknown = sorted(
            (o for k, o in self.world.objects.items() if self.world.visible(k) and (o.glossy or not o.known)),
            key=lambda o: o.x,
        )
        for i, o in enumerate(unknown):
            c = (int(o.y / 0.005), int(o.x / 0.005))
            cells = np.array([[c[0] + dr, c[1] + dc] for dr in range(3) for dc in range(-3, 4)])
            segs.append(Segment(i, cells, np.array([o.x, o.y, 0.1]), np.array([0.0, 1.0, 0.0]), 0.001))
        return SearchState(objects=objects, segments=tuple(segs), target=target)

    def stats(self):
        return {"frames": self.frames}

    def free_to_m(self, point_shelf, direction_shelf):
        return None

    def image(self):
        return np.zeros((20, 30, 3), np.uint8)

    def picture(self, title, locations, motion_shelf, segments=(), order=()):
        self.pictures = [*getattr(self, "pictures", []), (title, [loc.key for loc in locations], motion_shelf)]
        self.orders = [*getattr(self, "orders", []), list(order)]
        return self.image()


class ToyArm:
    def __init__(self, world: ToyWorld, fault_on: str | None = None):
        self.world, self.fault_on = world, fault_on
        self.calls: list[str] = []
        self.stopped = False

    def home(self) -> None:
        self.calls.append("home")

    def stop(self) -> None:
        self.stopped = True

    def remove(self, point_shelf, name: str, *, free_to_m=None) -> ActionResult:
        self.calls.append(f"remove {name}")
        if self.fault_on == name:
            raise ArmFault("protective stop", code="protective_stop")
        key = self.world.nearest(point_shelf, name)
        if key is None:
            return ActionResult(ok=False, fault="nothing there")
        del self.world.objects[key]
        self.world.removed.append(key)
        return ActionResult(ok=True, removed_count=1, duration_s=5.0)

    def push(self, contact_shelf, direction_shelf, distance_m, *, free_to_m=None) -> ActionResult:
        self.calls.append("push")
        key = self.world.nearest(contact_shelf)
        if key is not None:
            self.world.objects[key].glossy = False
        return ActionResult(ok=True, duration_s=3.0)


def closest_first(state: SearchState):
    accessible = [o for o in state.objects if not o.blocked_by]
    if accessible:
        return Remove(min(accessible, key=lambda o: o.distance_m).key)
    for s in state.segments:
        if s.segment_id not in state.pushed:
            return Push(s.segment_id)
    if state.objects:
        return Done("remaining known objects are inaccessible")
    return Done()


def fridge(**glossy) -> ToyWorld:
    """Two rows: milk, tea, can in front; juice hidden behind milk, cereal behind can."""
    objs = {
        "milk#0": ToyObject("milk", 0.15, 0.10),
        "tea#0": ToyObject("tea", 0.30, 0.10),
        "can#0": ToyObject("can", 0.45, 0.10),
        "juice#0": ToyObject("juice", 0.15, 0.25),
        "cereal#0": ToyObject("cereal", 0.46, 0.28),
    }
    for k, v in glossy.items():
        objs[k.replace("_", "#")].glossy = v
    return ToyWorld(objs)


def run(world, tmp_path, planner=closest_first, arm=None, camera=None, truth=True, perceive=None, shelf=None,
        **cfg):
    config = SearchConfig(**{"frames": 2, "save_images": False, **cfg})
    with EpisodeLog(tmp_path / "run") as log:
        result = run_episode(
            camera or ToyCamera(world), arm or ToyArm(world), perceive or make_perceive(world), planner,
            config, log, mapper=ToyMapper(world), shelf=shelf, truth=world.truth if truth else None,
        )
    return result, read_episode(tmp_path / "run")


def test_all_objects_mode_finds_hidden_objects_front_to_back(tmp_path):
    world = fridge()
    result, ep = run(world, tmp_path)
    assert result.success and result.status == "done"
    assert sorted(result.found) == ["can#0", "cereal#0", "juice#0", "milk#0", "tea#0"]
    assert result.truth_missed == []
    assert result.removals == 5 and result.pushes == 0 and result.steps == 5
    assert set(world.removed[:3]) == {"milk#0", "tea#0", "can#0"}  # front row first
    assert ep.end["success"] is True
    assert [s["action"]["kind"] for s in ep.steps] == ["remove"] * 5 + ["done"]
    # Juice is hidden at step 1 and seen at step 2 after milk is gone.
    assert "juice#0" in ep.steps[0]["truth"]["hidden"]
    assert ep.steps[0]["frames"] == 2


def test_glossy_object_is_found_only_after_one_push(tmp_path):
    world = fridge(tea_0=True)
    result, ep = run(world, tmp_path)
    assert result.success
    assert result.pushes == 1
    kinds = [s["action"]["kind"] for s in ep.steps]
    push_step = kinds.index("push")
    # Before the push tea is not recognised; right after it is.
    assert "tea#0" not in ep.steps[push_step]["found_so_far"]
    assert "tea#0" in ep.steps[push_step + 1]["found_so_far"]
    assert ep.steps[push_step]["segments"][0]["pushed"] is False


@pytest.mark.parametrize("pushes", [1, 2])
def test_unknown_segment_is_pushed_pushes_per_segment_times_then_episode_ends(tmp_path, pushes):
    world = fridge()
    world.objects["box#0"] = ToyObject("box", 0.30, 0.30, known=False)
    # Tea goes first, then the unknown box becomes visible and is pushed (twice by default; the thesis once).
    result, ep = run(world, tmp_path, pushes_per_segment=pushes)
    assert result.status == "done" and result.success
    assert result.pushes == pushes
    kinds = [s["action"]["kind"] for s in ep.steps]
    assert kinds[-1 - pushes:] == ["push"] * pushes + ["done"]
    assert [s["pushed"] for s in ep.steps[-2]["segments"]] == [False]  # before its last push
    assert [s["pushed"] for s in ep.steps[-1]["segments"]] == [True]


def test_missed_hidden_object_is_scored_as_failure(tmp_path):
    world = fridge(cereal_0=True)

    def never_push(state):  # a planner that ignores unknown segments
        if state.objects:
            return Remove(min(state.objects, key=lambda o: o.distance_m).key)
        return Done()

    result, ep = run(world, tmp_path, planner=never_push)
    assert result.status == "done"
    assert not result.success
    assert result.truth_missed == ["cereal#0"]
    assert ep.end["truth_missed"] == ["cereal#0"]


def test_decisions_do_not_depend_on_ground_truth(tmp_path):
    with_truth, _ = run(fridge(tea_0=True), tmp_path / "a")
    without, ep = run(fridge(tea_0=True), tmp_path / "b", truth=False)
    assert with_truth.removal_sequence == without.removal_sequence
    assert with_truth.pushes == without.pushes
    assert "truth" not in ep.steps[0]
    assert without.truth_missed is None and without.success


def test_target_mode_stops_when_target_is_seen(tmp_path):
    world = fridge()
    result, ep = run(world, tmp_path, target="juice")
    assert result.success and result.status == "target found"
    assert result.removal_sequence == ["milk#0"]  # closest first: milk (x=0.15) ties go by order
    assert ep.steps[-1]["action"] == {"kind": "done", "reason": "target juice found"}
    assert "juice#0" in world.objects  # found, not removed


def test_target_absent_runs_until_nothing_remains_and_says_so(tmp_path):
    from clutter_search.report import summary_line

    result, ep = run(fridge(), tmp_path, target="yoghurt")
    assert result.status == "target not on the shelf" and not result.success
    assert result.removals == 5  # every hidden region emptied first
    line = summary_line(ep)
    assert line.startswith("NOT ON THE SHELF (target not on the shelf)")
    assert "missed" not in line  # a target run does not look for the others


def test_step_limit_observes_once_more_but_does_not_act(tmp_path):
    world = fridge()
    arm = ToyArm(world)
    result, ep = run(world, tmp_path, arm=arm, max_steps=2)
    assert result.status == "step limit" and not result.success
    assert result.steps == 2 and len(world.removed) == 2
    assert len(ep.steps) == 3 and ep.steps[-1]["action"]["reason"] == "step limit"


def test_arm_fault_stops_the_arm_and_ends_the_log(tmp_path):
    world = fridge()
    arm = ToyArm(world, fault_on="tea")
    result, ep = run(world, tmp_path, arm=arm)
    assert result.status == "arm fault" and not result.success
    assert arm.stopped
    assert "protective_stop" in result.fault
    assert ep.steps[-1]["result"]["ok"] is False
    assert ep.end["status"] == "arm fault"


@pytest.mark.parametrize("exc", [KeyboardInterrupt, RuntimeError])
def test_interrupt_or_crash_leaves_a_readable_log(tmp_path, exc):
    world = fridge()
    arm = ToyArm(world)
    camera = ToyCamera(world, fail_after=5, exc=exc)  # 2 frames per step: dies in step 3
    with pytest.raises(exc):
        run(world, tmp_path, arm=arm, camera=camera)
    ep = read_episode(tmp_path / "run")
    assert len(ep.steps) == 2
    assert ep.end is not None and ep.end["success"] is False
    assert ep.end["status"] == "interrupted" if exc is KeyboardInterrupt else ep.end["status"].startswith("error")
    assert arm.stopped


def test_planner_choosing_an_unknown_key_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="not among the recognised objects"):
        run(fridge(), tmp_path, planner=lambda s: Remove("ghost#0"))
    assert read_episode(tmp_path / "run").end["status"].startswith("error: ValueError")


def test_keys_stay_stable_when_per_frame_numbering_changes(tmp_path):
    """Two cans: per-frame numbering goes right-to-left; removing one must not rename the other."""
    world = ToyWorld({
        "can#0": ToyObject("can", 0.15, 0.10),
        "can#1": ToyObject("can", 0.45, 0.05),
    })
    result, ep = run(world, tmp_path, perceive=make_perceive(world, reverse_instances=True))
    assert result.success
    # Step 1 numbers the right can 0, left can 1; after the right one goes the left one
    # is numbered 0 by perception, but the loop keeps calling it can#1.
    first = {d["key"]: d["point_shelf"][0] for d in ep.steps[0]["detections"]}
    second = {d["key"]: d["point_shelf"][0] for d in ep.steps[1]["detections"]}
    assert second == {k: v for k, v in first.items() if k in second}
    assert result.removal_sequence == ["can#0", "can#1"]
    assert len(result.found) == 2


def test_tracker_opens_new_tracks_beyond_radius():
    tracker = ObjectTracker(radius_m=0.05)
    det = Detection("can", 0, 0.0, 30, np.zeros((4, 2)), (0.0, 0.0))
    a = ObjectLocation(det, np.zeros(3), np.array([0.1, 0.1, 0.0]), False)
    b = dataclasses.replace(a, point_shelf=np.array([0.3, 0.1, 0.0]))
    assert [loc.key for loc in tracker.assign([a], 1)] == ["can#0"]
    assert [loc.key for loc in tracker.assign([b], 2)] == ["can#1"]
    tracker.retire("can#0")
    assert [loc.key for loc in tracker.assign([a], 3)] == ["can#2"]


def test_merge_frames_keeps_the_best_detection_per_object():
    det = Detection("can", 0, 0.0, 30, np.zeros((4, 2)), (0.0, 0.0))
    a = ObjectLocation(det, np.zeros(3), np.array([0.1, 0.1, 0.0]), False)
    better = dataclasses.replace(a, detection=dataclasses.replace(det, inliers=60),
                                 point_shelf=np.array([0.11, 0.1, 0.0]))
    other = dataclasses.replace(a, point_shelf=np.array([0.4, 0.1, 0.0]))
    merged = merge_frames([[a], [better, other]], radius_m=0.05)
    assert [m.detection.inliers for m in merged] == [60, 30]


def test_images_are_written_per_step(tmp_path):
    world = fridge()
    mapper = ToyMapper(world)
    config = SearchConfig(frames=2, save_images=True, max_steps=1)
    with EpisodeLog(tmp_path / "run") as log:
        run_episode(ToyCamera(world), ToyArm(world), make_perceive(world), closest_first, config, log,
                    mapper=mapper, truth=world.truth)
    ep = read_episode(tmp_path / "run")
    images = ep.steps[0]["images"]
    assert (ep.run_dir / images["left"]).is_file()
    assert (ep.run_dir / images["grid"]).is_file()
    # the top view is titled with the step's action and shows the removal from the open front to the face
    title, keys, motion = mapper.pictures[0]
    removed = ep.steps[0]["action"]["key"]
    assert title == f"step 1: next: remove {removed}" and removed in keys
    assert motion[0][1] == 0.0 and np.allclose(motion[1], next(
        d["point_shelf"] for d in ep.steps[0]["detections"] if d["key"] == removed))
    assert mapper.orders[0][:1] == [removed]  # without a logged plan the order is the chosen removal


def test_object_the_arm_cannot_remove_is_given_up_after_two_attempts(tmp_path):
    world = fridge()
    arm = ToyArm(world)
    real_remove = arm.remove

    def remove(point_shelf, name, free_to_m=None):
        if name == "cereal":
            arm.calls.append(f"remove {name}")
            return ActionResult(ok=False, fault="unreachable")
        return real_remove(point_shelf, name)

    arm.remove = remove
    result, ep = run(world, tmp_path, arm=arm)
    assert arm.calls.count("remove cereal") == 2
    assert result.status == "done" and result.failed_actions == 2
    assert "cereal#0" in result.found and result.success  # found, just not removable
    last = ep.steps[-1]
    assert last["action"]["reason"] == "remaining known objects are inaccessible"
    assert last["objects"][0]["blocked_by"] == ["arm#unreachable"]


def test_contacts_with_removed_objects_do_not_count_against_the_shelf(tmp_path):
    world = fridge()
    arm = ToyArm(world)
    real_remove = arm.remove

    def remove(point_shelf, name, free_to_m=None):
        result = real_remove(point_shelf, name)
        if name == "tea":
            result.contacts = ["milk#0"]  # milk went first: it lies in the drop zone
        if name == "can":
            result.contacts = ["cereal#0"]  # still on the shelf
        return result

    arm.remove = remove
    result, _ = run(world, tmp_path, arm=arm)
    assert world.removed[:3] == ["milk#0", "tea#0", "can#0"]
    assert result.removals == 5
    assert result.contact_free_removals == 3
    assert result.shelf_contact_free_removals == 4


def test_detections_outside_the_compartment_are_ignored(tmp_path):
    from clutter_search.interfaces import ShelfGeometry

    world = fridge()
    world.objects["jam#0"] = ToyObject("jam", 0.30, 0.70)  # behind the back wall (depth 0.40)
    result, ep = run(world, tmp_path, shelf=ShelfGeometry(), max_steps=8)
    assert "jam#0" not in result.found
    assert ep.steps[-1]["ignored_detections"][0]["object"] == "jam"
    assert result.status == "done" and result.removals == 5


def test_each_step_logs_the_planners_reasoning_and_replay_shows_it(tmp_path, capsys):
    from clutter_search.cli import main
    from planners.explain import explain

    world = fridge()
    with EpisodeLog(tmp_path / "run") as log:
        run_episode(ToyCamera(world), ToyArm(world), make_perceive(world), closest_first,
                    SearchConfig(frames=2, save_images=False), log, mapper=ToyMapper(world), truth=world.truth,
                    explain=lambda state: explain(closest_first, state))
    ep = read_episode(tmp_path / "run")
    removals = [s for s in ep.steps if s["action"]["kind"] == "remove"]
    for step in removals:
        plan = step["plan"]
        assert plan["order"][0] == step["action"]["key"]  # the planner's choice heads the order it would follow
        assert step["action"]["key"] in [c["key"] for c in plan["candidates"]]
        assert "explain_s" in step["timings_s"]
    assert main(["replay", "--plans", str(tmp_path / "run")]) == 0
    out = capsys.readouterr().out
    first = removals[0]
    assert f"step 1: remove {first['action']['key']}; would remove {' -> '.join(first['plan']['order'])}" in out


def test_the_loop_reports_progress_after_each_step(tmp_path):
    world = fridge()
    lines: list[str] = []
    with EpisodeLog(tmp_path / "run") as log:
        run_episode(ToyCamera(world), ToyArm(world), make_perceive(world), closest_first,
                    SearchConfig(frames=2, save_images=False), log, mapper=ToyMapper(world), truth=world.truth,
                    progress=lines.append)
    ep = read_episode(tmp_path / "run")
    assert len(lines) == len(ep.steps)
    assert lines[0].startswith(f"step 1: remove {ep.steps[0]['action']['key']} -> ok")
    assert " of 5 | " in lines[0] and lines[-1].startswith(f"step {len(ep.steps)}: done")
