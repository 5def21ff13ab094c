"""Removal table and HTML report from episode logs (hand-written logs, tiny images)."""

from __future__ import annotations

import numpy as np

from clutter_search.episode_log import EpisodeLog, read_episode
from clutter_search.interfaces import Detection, ObjectLocation
from clutter_search.drawing import draw_detections
from clutter_search.report import removal_table, write_report


def _location(name="tea", blocked=False):
    quad = np.array([[10.0, 10.0], [50.0, 10.0], [50.0, 40.0], [10.0, 40.0]])
    det = Detection(name, 0, 30.0, 42, quad, (30.0, 25.0))
    return ObjectLocation(det, np.zeros(3), np.array([0.1, 0.2, 0.1]), blocked)


def _write_log(run_dir, end=True):
    with EpisodeLog(run_dir) as log:
        log.start(config={"frames": 2, "target": None}, scene="fridge-default", seed=None,
                  planner="closest-first")
        img = np.zeros((60, 80, 3), np.uint8)
        left = log.save_image(1, "left", draw_detections(img, [_location()]), "jpg")
        grid = log.save_image(1, "grid", np.full((20, 30, 3), 255, np.uint8))
        log.step({
            "step": 1, "action": {"kind": "remove", "key": "tea#0"},
            "detections": [{"key": "tea#0", "view_angle_deg": 30.0, "inliers": 42,
                            "point_shelf": [0.1, 0.2, 0.1], "blocked": False, "truth_key": "tea#0"}],
            "result": {"ok": True, "duration_s": 6.5, "contacts": []},
            "found_so_far": ["tea#0"], "images": {"left": left, "grid": grid},
            "map": {"observed": 10, "hidden": 5}, "segments": [],
            "truth": {"visible": ["tea#0"], "hidden": ["milk#0 <b>"]},
        })
        log.step({
            "step": 2, "action": {"kind": "push", "segment_id": 3},
            "detections": [], "result": {"ok": False, "fault": "no contact", "duration_s": 2.0},
            "found_so_far": ["tea#0"],
        })
        if end:
            log.step({"step": 3, "action": {"kind": "done", "reason": "nothing hidden remains"},
                      "detections": [], "found_so_far": ["tea#0"]})
            log.end({"success": True, "status": "done", "steps": 2, "removals": 1, "pushes": 0,
                     "wall_time_s": 3.2, "removal_sequence": ["tea#0"], "truth_missed": []})


def test_draw_detections_marks_quads_without_touching_the_input():
    img = np.zeros((60, 80, 3), np.uint8)
    out = draw_detections(img, [_location(), _location("can", blocked=True)])
    assert out.shape == img.shape and out.dtype == np.uint8
    assert img.max() == 0
    assert out[10, 30].any()  # on the quad's top edge
    grey = draw_detections(np.zeros((60, 80), np.uint8), [])
    assert grey.shape == (60, 80, 3)


def test_removal_table_lists_actions_and_summary(tmp_path):
    _write_log(tmp_path)
    table = removal_table(read_episode(tmp_path))
    lines = table.splitlines()
    assert lines[0].split()[:3] == ["step", "action", "object"]
    assert "remove" in lines[2] and "tea#0" in lines[2] and "ok" in lines[2] and "6.5" in lines[2]
    assert "push" in lines[3] and "FAILED no contact" in lines[3]
    assert "SUCCESS (done): 2 steps, 1 removals, 0 pushes" in table
    assert "removal sequence: tea#0" in table


def test_removal_table_of_an_unfinished_log(tmp_path):
    _write_log(tmp_path, end=False)
    with open(tmp_path / "episode.jsonl", "a") as fh:
        fh.write('{"type":"step","st')
    table = removal_table(read_episode(tmp_path))
    assert "no end record: the episode did not finish (last line truncated); 2 steps logged" in table


def test_report_html_has_images_table_and_escapes(tmp_path):
    _write_log(tmp_path)
    out = write_report(tmp_path)
    assert out == tmp_path / "report.html"
    text = out.read_text()
    assert "<img src='images/step001_left.jpg'" in text
    assert "<img src='images/step001_grid.png'" in text
    assert "milk#0 &lt;b&gt;" in text
    assert "<h2 id='step2'>Step 2: push segment 3</h2>" in text
    assert "SUCCESS" in text


def test_the_report_opens_with_a_picture_of_the_whole_episode(tmp_path):
    import cv2

    from clutter_search.episode_picture import episode_actions

    _write_log(tmp_path)
    text = write_report(tmp_path).read_text()
    assert "<img src='episode.png' alt='the whole episode from above" in text
    # the strip: step 1's thumbnail pair links to its section; step 2 has no images, so no thumbnails
    assert ("<a href='#step1'><img src='images/step001_left.jpg' alt='left, step 1'><img "
            "src='images/step001_grid.png' alt='grid, step 1'><br>step 1: remove tea#0</a>") in text
    assert "href='#step2'" not in text.split("<div class='strip'>")[1].split("</div>")[0]
    assert "<a href='episode.jsonl'>episode.jsonl</a>" in text
    assert cv2.imread(str(tmp_path / "progress.png")) is not None
    picture = cv2.imread(str(tmp_path / "episode.png"))
    assert picture is not None and picture.shape[0] > 400 and picture.shape[1] > 600
    # the removal at its face, in view at step 1; the push is left out (its segment is not in the log)
    actions = episode_actions(read_episode(tmp_path))
    assert actions == [{"step": 1, "kind": "remove", "label": "tea#0", "xy": [0.1, 0.2], "ok": True,
                        "was_hidden": False}]


def test_a_push_is_drawn_at_its_segments_contact_point(tmp_path):
    from clutter_search.episode_picture import episode_actions

    with EpisodeLog(tmp_path) as log:
        log.start(config={}, scene=None, seed=None, planner="closest-first")
        log.step({"step": 1, "action": {"kind": "push", "segment_id": 2}, "detections": [],
                  "segments": [{"segment_id": 2, "contact_shelf": [0.3, 0.1, 0.04], "push_dir_shelf": [0, 1, 0]}],
                  "result": {"ok": True}})
    (push,) = episode_actions(read_episode(tmp_path))
    assert push["kind"] == "push" and push["xy"] == [0.3, 0.1] and push["dir"] == [0, 1]


def test_the_progress_plot_follows_the_hidden_area_and_the_objects_found(tmp_path):
    from clutter_search.episode_picture import write_progress_plot

    with EpisodeLog(tmp_path) as log:
        log.start(config={}, scene=None, seed=None, planner="closest-first")
        for n, (hidden, found) in enumerate([(0.17, 3), (0.09, 4), (0.0, 6)], start=1):
            log.step({"step": n, "action": {"kind": "remove", "key": f"k{n}#0"}, "map": {"hidden_m2": hidden},
                      "found_so_far": [f"o{i}" for i in range(found)]})
    from clutter_search.episode_picture import progress_series

    steps, hidden, found = progress_series(read_episode(tmp_path))
    assert steps == [1, 2, 3] and np.allclose(hidden, [1700, 900, 0]) and found == [3, 4, 6]
    path = write_progress_plot(read_episode(tmp_path), tmp_path / "progress.png")
    import cv2

    image = cv2.imread(str(path))
    assert image is not None and image.shape[1] > image.shape[0] > 200
    with EpisodeLog(tmp_path / "empty") as log:
        log.start(config={}, scene=None, seed=None, planner="closest-first")
    assert write_progress_plot(read_episode(tmp_path / "empty"), tmp_path / "none.png") is None
