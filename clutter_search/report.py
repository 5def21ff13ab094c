"""Looking back at an episode: the removal table and an HTML report with step images."""

from __future__ import annotations

import html
import logging
import os
from pathlib import Path
from typing import Any

from clutter_search.atomic_io import atomic_write
from clutter_search.episode_log import Episode, read_episode
from clutter_search.episode_records import TARGET_ABSENT, describe_action
from clutter_search.interfaces import ActionKind

logger = logging.getLogger(__name__)


def _what(rec: dict[str, Any], action: dict[str, Any]) -> tuple[str, str | None]:
    """What a step's action acted on, and the ground-truth instance of it (removals only)."""
    kind = action.get("kind")
    if kind == ActionKind.REMOVE:
        what = action.get("key", "?")
        det = next((d for d in rec.get("detections", []) if d.get("key") == what), None)
        return what, det.get("truth_key") if det else None
    if kind in (ActionKind.PUSH, ActionKind.CLEAR):
        return f"segment {action.get('segment_id')}", None
    return action.get("reason", ""), None


def _outcome(kind: str | None, result: dict[str, Any]) -> str:
    if kind == ActionKind.DONE:
        return "-"
    if result.get("ok"):
        contacts = result.get("contacts") or []
        return "ok" + (f" (touched {', '.join(contacts)})" if contacts else "")
    return f"FAILED {result.get('fault') or ''}".strip()


def removal_rows(episode: Episode) -> list[dict[str, Any]]:
    """One row per action of the episode: step, action, target, result, found so far."""
    rows = []
    for rec in episode.steps:
        action = rec.get("action", {})
        kind = action.get("kind", "?")
        what, truth = _what(rec, action)
        result = rec.get("result") or {}
        outcome = _outcome(kind, result)
        rows.append({
            "step": rec.get("step"),
            "action": kind,
            "what": what,
            "truth": truth,
            "result": outcome,
            "duration_s": result.get("duration_s"),
            "seen": len(rec.get("detections", [])),
            "found": len(rec.get("found_so_far", [])),
        })
    return rows


def removal_table(episode: Episode) -> str:
    """The removal sequence as a fixed-width text table, with the summary below."""
    rows = removal_rows(episode)
    show_truth = any(r["truth"] for r in rows)
    headers = ["step", "action", "object / segment"] + (["ground truth"] if show_truth else []) + [
        "result", "arm s", "seen", "found"]
    body = []
    for r in rows:
        dur = "" if r["duration_s"] is None else f"{r['duration_s']:.1f}"
        cells = [str(r["step"]), r["action"], str(r["what"])] + ([r["truth"] or ""] if show_truth else []) + [
            r["result"], dur, str(r["seen"]), str(r["found"])]
        body.append(cells)
    widths = [max(len(h), *(len(c[i]) for c in body)) if body else len(h) for i, h in enumerate(headers)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(headers, widths)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.ljust(w) for c, w in zip(cells, widths)) for cells in body]
    lines.append("")
    lines.append(summary_line(episode))
    return "\n".join(lines)


def summary_line(episode: Episode) -> str:
    """One line: success, status, counts, removal sequence (or that the log has no end)."""
    end = episode.end
    if end is None:
        note = " (last line truncated)" if episode.truncated else ""
        return f"no end record: the episode did not finish{note}; {len(episode.steps)} steps logged"
    seq = " -> ".join(end.get("removal_sequence") or []) or "none"
    verdict = "SUCCESS" if end.get("success") else "FAILURE"
    if end.get("status") == TARGET_ABSENT:
        verdict = "NOT ON THE SHELF"
    text = (f"{verdict} ({end.get('status')}): "
            f"{end.get('steps')} steps, {end.get('removals')} removals, {end.get('pushes')} pushes, "
            + (f"{end['clears']} unknown things cleared, " if end.get("clears") else "")
            + f"{end.get('wall_time_s', 0.0):.1f} s; removal sequence: {seq}")
    if end.get("removals") and end.get("shelf_contact_free_removals") is not None:
        text += (f"; removals touching nothing on the shelf: "
                 f"{end['shelf_contact_free_removals']}/{end['removals']}")
    if end.get("truth_missed") and not end.get("target"):  # a target run does not look for the others
        text += f"; missed (ground truth): {', '.join(end['truth_missed'])}"
    if episode.resumes:
        text += "; resumed " + ", ".join(f"after step {r.get('after_step')} ({r.get('interrupted')})"
                                         for r in episode.resumes)
    if (episode.start or {}).get("arm") == "teleport":
        text += "; arm times are the teleport arm's constants, not simulated motion"
    return text


def plan_lines(episode: Episode) -> list[str]:
    """Each step's planner reasoning (the step record's ``plan``, ``planners.explain``) as text lines."""
    lines = []
    for rec in episode.steps:
        plan = rec.get("plan")
        if not plan:
            continue
        order = " -> ".join(plan.get("order") or []) or "nothing to remove"
        lines.append(f"step {rec.get('step')}: {describe_action(rec.get('action', {}))}; would remove {order} "
                     f"(expected time {plan.get('expected_time_s', 0.0):.1f} s)")
        unit = plan.get("revealed_unit", "")
        for c in plan.get("candidates") or []:
            per_s = c.get("revealed_per_s")
            lines.append(f"    {c['key']:<20} remove {c['remove_time_s']:5.1f} s  reveals {c['revealed']:.4f} {unit}"
                         f"  per s {'-' if per_s is None else f'{per_s:.5f}'}  at {c['distance_m']:.2f} m")
    return lines or ["no planner reasoning in this log (logged since clutter-search 2026-12)"]


def _esc(value: Any) -> str:
    return html.escape("" if value is None else str(value))


def write_report(run: str | os.PathLike[str]) -> Path:
    """Write ``RUN/report.html``: summary, the episode's picture (``RUN/episode.png``), removal table, per-step
    images and detections."""
    episode = read_episode(run)
    run_dir = episode.run_dir
    start = episode.start or {}
    rows = removal_rows(episode)
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>clutter-search episode {_esc(run_dir.name)}</title>",
        "<style>body{font-family:sans-serif;margin:1.5em}table{border-collapse:collapse}"
        "td,th{border:1px solid #bbb;padding:2px 6px;text-align:left}"
        ".imgs img{max-width:48%;margin-right:1%;vertical-align:top}"
        ".ok{color:#070}.bad{color:#a00}.strip{white-space:nowrap;overflow-x:auto}"
        ".strip a{display:inline-block;margin-right:8px;text-align:center;font-size:small}"
        ".strip img{height:80px;margin:1px}</style></head><body>",
        f"<h1>Episode {_esc(run_dir.name)}</h1>",
        f"<p class='{'ok' if (episode.end or {}).get('success') else 'bad'}'>{_esc(summary_line(episode))}</p>",
    ]
    parts.append("<p>log: <a href='episode.jsonl'>episode.jsonl</a> (one JSON record per line: start, steps, "
                 "end); replay it with <code>clutter-search replay --plans</code></p>")
    if episode.steps:
        from clutter_search.episode_picture import write_episode_picture, write_progress_plot

        picture = write_episode_picture(episode, run_dir / "episode.png")
        progress = write_progress_plot(episode, run_dir / "progress.png")
        parts.append(f"<p><img src='{_esc(picture.name)}' alt='the whole episode from above: every action where "
                     f"and in which order' style='max-width:60%'> <img src='{_esc(progress.name)}' "
                     "alt='hidden area and objects found per step' style='max-width:38%'></p>")
        parts.append(_strip(episode))
    config = start.get("config") or {}
    scene = start.get("scene")
    scene_name = scene.get("name") if isinstance(scene, dict) else scene
    parts.append("<p>")
    parts.append(f"scene: {_esc(scene_name)}; seed: {_esc(start.get('seed'))}; "
                 f"planner: {_esc(start.get('planner'))}; target: {_esc(config.get('target'))}; "
                 f"frames per step: {_esc(config.get('frames'))}; object DB: {_esc(start.get('object_db_digest'))}")
    parts.append("</p>")
    parts.append("<h2>Actions</h2><table><tr><th>step</th><th>action</th><th>object / segment</th>"
                 "<th>ground truth</th><th>result</th><th>arm s</th><th>seen</th><th>found</th></tr>")
    for r in rows:
        dur = "" if r["duration_s"] is None else f"{r['duration_s']:.1f}"
        parts.append("<tr>" + "".join(f"<td>{_esc(v)}</td>" for v in (
            r["step"], r["action"], r["what"], r["truth"], r["result"], dur, r["seen"], r["found"])) + "</tr>")
    parts.append("</table>")
    for rec in episode.steps:
        parts.append(f"<h2 id='step{_esc(rec.get('step'))}'>Step {_esc(rec.get('step'))}: "
                     f"{_esc(describe_action(rec.get('action', {})))}</h2>")
        images = rec.get("images") or {}
        if images:
            parts.append("<div class='imgs'>")
            for kind in ("left", "grid"):
                if kind in images and (run_dir / images[kind]).is_file():
                    parts.append(f"<img src='{_esc(images[kind])}' alt='{kind} image, step {_esc(rec.get('step'))}'>")
            parts.append("</div>")
        dets = rec.get("detections", [])
        if dets:
            parts.append("<table><tr><th>key</th><th>view angle</th><th>inliers</th><th>x, y, z (shelf, m)</th>"
                         "<th>blocked</th><th>ground truth</th></tr>")
            for d in dets:
                p = d.get("point_shelf") or []
                pos = ", ".join("" if v is None else f"{v:.3f}" for v in p)
                angle = d.get("view_angle_deg")
                parts.append("<tr>" + "".join(f"<td>{_esc(v)}</td>" for v in (
                    d.get("key"), "" if angle is None else f"{angle:.1f}", d.get("inliers"), pos,
                    "yes" if d.get("blocked") else "no", d.get("truth_key"))) + "</tr>")
            parts.append("</table>")
        stats = rec.get("map") or {}
        segs = rec.get("segments") or []
        parts.append(f"<p>map: {_esc(', '.join(f'{k} {v}' for k, v in stats.items()))}; "
                     f"unknown segments: {len(segs)}"
                     + (f" ({_esc(', '.join(_segment_text(s) for s in segs))})" if segs else "")
                     + "</p>")
        truth = rec.get("truth")
        if truth:
            parts.append(f"<p>ground truth visible: {_esc(', '.join(truth.get('visible', [])))}; "
                         f"hidden: {_esc(', '.join(truth.get('hidden', [])) or 'none')}</p>")
    parts.append("</body></html>")
    out = atomic_write(run_dir / "report.html", "\n".join(parts))
    logger.info("wrote %s", out)
    return out


def _strip(episode: Episode) -> str:
    """One thumbnail pair (left image, top view) per step, each a link to the step's section."""
    cells = []
    for rec in episode.steps:
        images = rec.get("images") or {}
        thumbs = "".join(f"<img src='{_esc(images[k])}' alt='{k}, step {_esc(rec.get('step'))}'>"
                         for k in ("left", "grid") if k in images and (episode.run_dir / images[k]).is_file())
        if thumbs:
            cells.append(f"<a href='#step{_esc(rec.get('step'))}'>{thumbs}<br>step {_esc(rec.get('step'))}: "
                         f"{_esc(describe_action(rec.get('action', {})))}</a>")
    return f"<div class='strip'>{''.join(cells)}</div>" if cells else ""


def _segment_text(segment: dict[str, Any]) -> str:
    return str(segment.get("segment_id")) + (" pushed" if segment.get("pushed") else "")
