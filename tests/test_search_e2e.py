"""One short search episode end to end: pybullet world, rendered stereo, real perception,
grid map, planner, simulated UR5e, log, replay table and report.

Full resolution with one frame per step (about 20 s here): at half resolution the
tea box at 0.9 m is not recognised (see the issue notes).
"""

from __future__ import annotations

import pytest

from clutter_search.episode_log import read_episode
from clutter_search.report import removal_table, write_report
from clutter_search.search import SearchConfig
from clutter_search.sim.scenes import ObjectPlacement, SceneSpec
from clutter_search.wiring import EpisodeSpec, run_spec
from conftest import hidden_behind_unknown_pack, unknown_can_in_front


@pytest.fixture(scope="module")
def hidden_tea_episode(tmp_path_factory):
    """A cereal box in front of a tea box that the camera cannot see."""
    scene = SceneSpec("hidden-tea", (
        ObjectPlacement("cereal_box", 0, 0.30, 0.09),
        ObjectPlacement("tea_box", 0, 0.30, 0.30),
    ))
    spec = EpisodeSpec(scene=scene, planner="closest-first", resolution="full",
                          config=SearchConfig(frames=1, max_steps=6))
    return run_spec(spec, tmp_path_factory.mktemp("runs"), run_id="e2e")


def test_episode_finds_the_hidden_object(hidden_tea_episode):
    result, run_dir = hidden_tea_episode
    assert result.status == "done", result
    assert result.success
    assert result.truth_missed == []
    assert result.removal_sequence_truth == ["cereal_box#0", "tea_box#0"]
    ep = read_episode(run_dir)
    assert "tea_box#0" in ep.steps[0]["truth"]["hidden"]
    assert [d["object"] for d in ep.steps[0]["detections"]] == ["cereal_box"]
    assert ep.end["removals"] == 2 and ep.end["success"] is True
    assert ep.start["versions"]["pybullet"] is not None
    assert ep.start["object_db_digest"].startswith("sha256:")


def test_replay_and_report_of_the_episode(hidden_tea_episode):
    _, run_dir = hidden_tea_episode
    table = removal_table(read_episode(run_dir))
    assert "SUCCESS (done)" in table and "cereal_box#0 -> tea_box#0" in table
    html = write_report(run_dir).read_text()
    assert "images/step001_left.png" in html and "images/step001_grid.png" in html
    assert (run_dir / "images" / "step001_grid.png").is_file()


def test_an_unknown_thing_in_front_of_a_known_object_is_pushed_then_cleared(tmp_path):
    """A coffee can the database does not know stands in front of a cereal box that hides a tea box.

    The thesis's loop pushes the unknown segment and, nothing revealed, would stop with the cereal
    box unreachable and the tea box never seen; the loop clears the can and goes on.
    """
    db, scene = unknown_can_in_front()
    spec = EpisodeSpec(scene=scene, planner="closest-first", resolution="full",
                          config=SearchConfig(frames=1, max_steps=8, save_images=False))
    result, run_dir = run_spec(spec, tmp_path, run_id="clear", db=db)
    kinds = [s["action"]["kind"] for s in read_episode(run_dir).steps]
    assert "push" in kinds and kinds.index("clear") > kinds.index("push"), kinds
    assert kinds.index("clear") < kinds.index("remove")
    assert result.clears == 1 and result.success, result
    assert result.removal_sequence_truth == ["cereal_box#0", "tea_box#0"]
    assert result.truth_missed == [] and result.shelf_contact_free_removals == 2


def test_an_unknown_pack_hiding_room_for_an_object_is_cleared_when_nothing_known_is_left(tmp_path):
    """`cereal_honey`, which no database knows, hides a tea box wholly. Once the juice carton is gone nothing
    known is in view or blocked; the loop used to push the pack and stop ("nothing hidden remains") with the
    tea box never seen. The area behind the pack can hold a known object, so the pack is cleared."""
    db, scene = hidden_behind_unknown_pack()
    spec = EpisodeSpec(scene=scene, planner="closest-first", resolution="full", arm="teleport",
                       config=SearchConfig(frames=1, max_steps=10, save_images=False))
    result, run_dir = run_spec(spec, tmp_path, run_id="clear-room", db=db)
    steps = read_episode(run_dir).steps
    kinds = [s["action"]["kind"] for s in steps]
    assert "clear" in kinds and kinds.index("push") < kinds.index("clear"), kinds
    at_clear = kinds.index("clear")
    cleared = steps[at_clear]
    assert [s for s in cleared["segments"] if s["segment_id"] == cleared["action"]["segment_id"]][0]["hides_m2"] > 0.01
    seen_tea = [i for i, s in enumerate(steps) if any(d["object"] == "tea_box" for d in s["detections"])]
    assert seen_tea and seen_tea[0] > at_clear, (seen_tea, at_clear)  # found only once the pack was gone
    assert result.success and "tea_box#0" in result.removal_sequence_truth, result
