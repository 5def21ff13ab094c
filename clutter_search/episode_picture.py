"""Pictures of a whole episode, from its log: the shelf from above with every action where and in which order,
and the hidden area and the objects found step by step.

Drawn with matplotlib (headless Agg) from ``episode.jsonl`` alone, so a
replayed or copied run gets it too (``report.write_report`` puts it at the
top of ``report.html``). Each removal is a numbered dot at the face where
the arm took the object (filled: in view at the first step; open: it was
hidden then and found later), each push an arrow at its contact point, a
known object the episode missed (with ground truth) a grey cross where it
stood; the camera is marked in front of the open front.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any

from clutter_search.episode_log import Episode
from clutter_search.plotting import pyplot, save_figure


def _point(step: dict[str, Any], key: str) -> list[float] | None:
    return next((d.get("point_shelf") for d in step.get("detections", []) if d.get("key") == key), None)


def episode_actions(episode: Episode) -> list[dict[str, Any]]:
    """The episode's actions with where they happened: step, kind, label, shelf x-y (m), push direction."""
    first_seen = {d.get("key") for d in (episode.steps[0].get("detections", []) if episode.steps else [])}
    out = []
    for step in episode.steps:
        action, result = step.get("action") or {}, step.get("result") or {}
        kind = action.get("kind")
        if kind == "remove":
            point = _point(step, action.get("key"))
            if point is not None:
                out.append({"step": step.get("step"), "kind": "remove", "label": action["key"], "xy": point[:2],
                            "ok": bool(result.get("ok")), "was_hidden": action["key"] not in first_seen})
        elif kind in ("push", "clear"):
            seg = next((s for s in step.get("segments", []) if s.get("segment_id") == action.get("segment_id")), None)
            if seg is not None and seg.get("contact_shelf") is not None:
                out.append({"step": step.get("step"), "kind": kind, "label": f"segment {seg['segment_id']}",
                            "xy": seg["contact_shelf"][:2], "dir": (seg.get("push_dir_shelf") or [0, 1])[:2],
                            "ok": bool(result.get("ok"))})
    return out


def write_episode_picture(episode: Episode, path: str | Path) -> Path:
    """Write the episode's overview PNG (about 1000x760 px) to path; returns it."""
    from matplotlib.patches import Rectangle

    from clutter_search.report import summary_line

    start, end = episode.start or {}, episode.end or {}
    shelf = start.get("shelf") or {}
    width, depth = float(shelf.get("width_m", 0.6)), float(shelf.get("depth_m", 0.4))
    fig, ax = pyplot().subplots(figsize=(10, 7.6), dpi=100)
    ax.add_patch(Rectangle((0, 0), width, depth, fill=False, linewidth=2, edgecolor="0.2"))
    ax.text(width / 2, -0.012, "open front", ha="center", va="top", color="0.3")
    cam2shelf = start.get("cam2shelf")
    if cam2shelf is not None:
        cx = float(cam2shelf[0][3])
        ax.annotate("camera (left lens)", xy=(cx, -0.03), xytext=(cx, -0.075), ha="center", color="0.2",
                    arrowprops={"arrowstyle": "->", "color": "0.2"})
    for n, act in enumerate(episode_actions(episode), start=1):
        x, y = act["xy"]
        colour = "tab:purple" if act["kind"] == "remove" else "tab:orange"
        if act["kind"] == "remove":
            ax.plot(x, y, "o", markersize=11, markeredgecolor=colour,
                    markerfacecolor="white" if act["was_hidden"] else colour)
        else:
            dx, dy = act["dir"]
            ax.annotate("", xy=(x + 0.04 * dx, y + 0.04 * dy), xytext=(x, y),
                        arrowprops={"arrowstyle": "-|>", "color": colour, "lw": 2})
        failed = "" if act["ok"] else " (failed)"
        ax.annotate(f"{n}. {act['kind']} {act['label']}{failed}", (x, y), xytext=(8, 6 + 9 * (n % 2)),
                    textcoords="offset points", fontsize=9, color="0.1")
    scene = start.get("scene")  # older logs name the scene only
    placements = {p.get("key"): p for p in (scene.get("placements") or [] if isinstance(scene, dict) else [])}
    for key in end.get("truth_missed") or []:
        p = placements.get(key)
        if p is not None:
            ax.plot(p["x_m"], p["y_m"], "x", color="0.45", markersize=12, mew=2)
            ax.annotate(f"missed {key}", (p["x_m"], p["y_m"]), xytext=(8, -12), textcoords="offset points",
                        fontsize=9, color="0.35")
    ax.plot([], [], "o", color="tab:purple", label="removed (in view at step 1)")
    ax.plot([], [], "o", markeredgecolor="tab:purple", markerfacecolor="white", label="removed (hidden at step 1)")
    ax.plot([], [], ">", color="tab:orange", label="pushed / cleared unknown segment")
    ax.plot([], [], "x", color="0.45", label="known object missed (ground truth)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, frameon=False)
    ax.set_xlim(-0.03, width + 0.03)
    ax.set_ylim(-0.1, depth + 0.03)
    ax.set_aspect("equal")
    ax.set_xlabel("shelf x (m), from the left wall")
    ax.set_ylabel("shelf y (m), into the shelf")
    ax.set_title("\n".join(textwrap.wrap(summary_line(episode), 110)[:3]), fontsize=9, loc="left")
    return save_figure(fig, path, bbox_inches="tight")


def progress_series(episode: Episode) -> tuple[list[int], list[float], list[int]]:
    """(step numbers, hidden area in cm^2 (NaN where not logged), objects found so far) of every step."""
    steps = [rec for rec in episode.steps if isinstance(rec.get("step"), int)]
    return ([rec["step"] for rec in steps],
            [(rec.get("map") or {}).get("hidden_m2", float("nan")) * 1e4 for rec in steps],
            [len(rec.get("found_so_far") or []) for rec in steps])


def write_progress_plot(episode: Episode, path: str | Path) -> Path | None:
    """Write the hidden area (m^2) and the objects found, per step, as a PNG; None for a log without steps."""
    numbers, hidden, found = progress_series(episode)
    if not numbers:
        return None
    fig, left = pyplot().subplots(figsize=(7, 3.2), dpi=100)
    left.plot(numbers, hidden, "o-", color="tab:blue")
    left.set_xlabel("step")
    left.set_ylabel("hidden area (cm²)", color="tab:blue")
    left.set_ylim(bottom=0)
    right = left.twinx()
    right.step(numbers, found, where="post", color="tab:green")
    right.plot(numbers, found, "s", color="tab:green")
    right.set_ylabel("objects found so far", color="tab:green")
    right.set_ylim(bottom=0, top=max(found + [1]) + 1)
    left.set_xticks(numbers)
    left.set_title("what stays hidden, what is found", loc="left", fontsize=10)
    return save_figure(fig, path, bbox_inches="tight")
