"""``clutter-search db``: list, show, validate and edit the object database (``db learn``: cli/db_learn.py)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from clutter_search.atomic_io import atomic_write
from clutter_search.cli import db_learn
from clutter_search.cli.arguments import image_size, positive_int
from clutter_search.objectdb import (
    DB_ENV_VAR,
    MODELS_DIR,
    SHAPES,
    MissingImageError,
    ModelView,
    ObjectDB,
    ObjectDBError,
    ObjectEntry,
    add_object,
    create_db,
    default_db_path,
    is_shipped_db,
    load_db,
    relative_image_path,
    remove_object,
    rename_object,
    save_db,
    validate_db,
    view_filename,
)

#: Model views build-sim renders per object, evenly spaced in yaw.
MODEL_VIEWS = 12
#: Camera distance of the model views, metres.
MODEL_DISTANCE_M = 1.0
#: Image size (width, height) the model views are rendered at, pixels: twice the camera's 1024x768, so that
#: fine label texture survives for SURF (docs/decisions.md); the object still stands at 1.0 m.
MODEL_RESOLUTION = (2048, 1536)
#: Missing images `db validate` lists by name; the rest are counted.
MISSING_LISTED = 5


def register(subparsers: argparse._SubParsersAction) -> None:
    db_help = (f"object database file (default: ${DB_ENV_VAR}, else the shipped object_db.xml: the checkout's, "
               "or the installed package's copy)")
    parser = subparsers.add_parser(
        "db", help="list, show, validate and edit the object database (object_db.xml)",
        description="Inspect and edit the object database (OpenCV FileStorage XML, thesis 4.0.6).",
    )
    parser.add_argument("--db", type=Path, default=None, help=db_help)
    parser.set_defaults(func=lambda args: _usage(parser))
    actions = parser.add_subparsers(title="actions", metavar="ACTION")
    # --db also after the action; SUPPRESS keeps the group's value when absent.
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--db", type=Path, default=argparse.SUPPRESS, help=db_help)

    p = actions.add_parser("list", parents=[common], help="one line per object")
    p.set_defaults(func=_guard(_cmd_list))

    p = actions.add_parser("show", parents=[common], help="an object's metadata and model views")
    p.add_argument("name")
    p.set_defaults(func=_guard(_cmd_show))

    p = actions.add_parser("validate", parents=[common], help="check a database file; exit 1 on any problem")
    p.add_argument("path", nargs="?", type=Path, help="file to check (default: --db)")
    p.set_defaults(func=_guard(_cmd_validate))

    p = actions.add_parser("new", parents=[common], help="write an empty database (no objects) to start from")
    p.add_argument("path", type=Path, help="database file to write; its folder is created")
    p.add_argument("--force", action="store_true", help="replace an existing file (its model images stay)")
    p.set_defaults(func=_guard(_cmd_new))

    p = actions.add_parser("add", parents=[common], help="add an object from its model images")
    p.add_argument("name", help="object name: letters, digits, '_' or '-', starting with a letter")
    p.add_argument("--images", nargs="+", required=True, type=Path, help="one image per view")
    p.add_argument("--angles", nargs="+", required=True, type=float, help="view angle of each image, degrees")
    p.add_argument("--shape", default="unknown", choices=SHAPES,
                   help="box or cylinder: localisation fits the object's yaw to that outline; unknown: no yaw fit "
                   "(default: unknown)")
    p.add_argument("--size", nargs=3, type=float, metavar=("W", "D", "H"), help="width depth height, metres")
    p.add_argument("--distance", type=float, default=MODEL_DISTANCE_M, help="camera distance of the views, metres")
    p.set_defaults(func=_guard(_cmd_add))

    p = actions.add_parser("remove", parents=[common], help="remove an object and its model images",
                           description="Remove an object from the database and delete its model images. Asks "
                           "first (or needs --yes when not at a terminal) if image files would be deleted or the "
                           "database is the shipped one.")
    p.add_argument("name")
    p.add_argument("--keep-images", action="store_true", help="leave the image files in place")
    p.add_argument("--yes", action="store_true", help="do not ask for confirmation")
    p.set_defaults(func=_guard(_cmd_remove))

    p = actions.add_parser("rename", parents=[common], help="rename an object (and its models/ folder)")
    p.add_argument("old", help="the object's name now")
    p.add_argument("new", help="its new name: letters, digits, '_' or '-', starting with a letter")
    p.set_defaults(func=_guard(_cmd_rename))

    db_learn.add_learn_action(actions, common, _guard)

    p = actions.add_parser("build-sim", parents=[common],
                           help="render every simulated object's model views at 1.0 m and write the database",
                           description="Render each simulated object type's model views (--views of them, evenly "
                           "spaced in yaw, at 1.0 m, by default at twice the camera resolution) and write them as "
                           "models/<name>/view_XXX.png next to the database (texture-less types also their "
                           "silhouettes, mask_XXX.png), which is replaced by one listing exactly the simulated "
                           "database types (not the distractors); view files of other angles in those folders are "
                           "deleted.")
    p.add_argument("--out", type=Path, help="database file to write (default: --db)")
    p.add_argument("--only", default=None, metavar="A,B",
                   help="render only these types and replace (or add) their entries; every other entry of the "
                        "database and its files stay exactly as they are")
    p.add_argument("--views", type=positive_int, default=MODEL_VIEWS,
                   help=f"views per object, evenly spaced over 360 degrees (default: {MODEL_VIEWS}, every "
                   f"{360 // MODEL_VIEWS} degrees)")
    p.add_argument("--resolution", type=image_size, default=MODEL_RESOLUTION, metavar="WxH",
                   help=f"camera image size the views are rendered at (default: {MODEL_RESOLUTION[0]}x"
                   f"{MODEL_RESOLUTION[1]}, twice the scene camera's 1024x768: model views at twice the camera "
                   "resolution keep fine label texture that SURF needs; the object still stands at 1.0 m, "
                   "the focal length scales with the width)")
    p.set_defaults(func=_guard(_cmd_build_sim))


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


def _db_path(args: argparse.Namespace) -> Path:
    return args.db if args.db is not None else default_db_path()


def _guard(handler):
    """Turn the errors a user can cause into one line on stderr and exit code 1."""

    def run(args: argparse.Namespace) -> int:
        try:
            return handler(args)
        except BrokenPipeError:
            # the reader went away (`db list | head`): silence the final flush too
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0
        except (ObjectDBError, OSError, KeyError, ImportError) as exc:
            message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            print(f"clutter-search db: error: {message}", file=sys.stderr)
            return 1

    return run


def _fmt_size(entry: ObjectEntry) -> str:
    if entry.size_m is None:
        return "size unknown"
    return "x".join(f"{v:.3f}" for v in entry.size_m) + " m"


def _cmd_list(args: argparse.Namespace) -> int:
    db = load_db(_db_path(args))
    width = max((len(n) for n in db.names), default=4)
    for entry in db:
        notes = ("  texture-less" if entry.textureless else "") + ("  provisional" if entry.provisional else "")
        print(f"{entry.name:<{width}}  {entry.shape:<8}  {_fmt_size(entry):<20}  {entry.model_count} views{notes}")
    print(f"{len(db)} objects in {db.path}")
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    db = load_db(_db_path(args))
    entry = db[args.name]
    print(f"name:       {entry.name}")
    print(f"shape:      {entry.shape}")
    print(f"size:       {_fmt_size(entry)} (width x depth x height)")
    print(f"distance:   {entry.distance_m:g} m")
    if entry.textureless:
        print("texture:    none (recognised by outline, size and colour; each view has a silhouette mask)")
    if entry.provisional:
        print("learned:    provisional (from an episode's frames of an unknown thing: check its views and size, "
              "give it a name with `db rename`, which makes it final)")
    if entry.color_bgr is not None:
        print(f"colour:     {' '.join(map(str, entry.color_bgr))} (blue green red)")
    print(f"views:      {entry.model_count}")
    for view in entry.views:
        mask = "" if view.mask_path is None else f"  mask {relative_image_path(db.folder, view.mask_path)}"
        print(f"  {view.angle_deg:7.2f} deg  {db.relative_image_path(view)}{mask}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    path = args.path if args.path is not None else _db_path(args)
    problems = validate_db(path)
    missing = [p for p in problems if isinstance(p, MissingImageError)]
    for problem in problems:
        if not isinstance(problem, MissingImageError):
            print(problem, file=sys.stderr)
    if missing:
        _print_missing(path, missing)
    if problems:
        print(f"{path}: {len(problems)} problem(s)", file=sys.stderr)
        return 1
    db = load_db(path)
    print(f"{path}: ok ({len(db)} objects, {sum(o.model_count for o in db)} model images)")
    return 0


def _print_missing(path: Path, missing: list[MissingImageError]) -> None:
    """Missing model images said once, with where their paths point, rather than one line each."""
    print(f"{path}: {len(missing)} model image(s) missing. Image paths are relative to the database's folder, "
          f"{missing[0].folder.absolute()}: a database copied elsewhere needs its {MODELS_DIR}/ folder beside it.",
          file=sys.stderr)
    for problem in missing[:MISSING_LISTED]:
        where = f" (line {problem.line})" if problem.line is not None else ""
        print(f"  {problem.field}{where}: {problem.image}", file=sys.stderr)
    if len(missing) > MISSING_LISTED:
        print(f"  ... and {len(missing) - MISSING_LISTED} more", file=sys.stderr)


def _cmd_new(args: argparse.Namespace) -> int:
    create_db(args.path, force=args.force)
    print(f"wrote {args.path}: an empty database; add objects with "
          f"`clutter-search db --db {args.path} add NAME --images ... --angles ...`")
    return 0


def existing_db_path(args: argparse.Namespace) -> Path:
    """The database to add to: ObjectDBError saying how to start one when it does not exist."""
    path = _db_path(args)
    if not os.path.lexists(path):
        raise ObjectDBError(path, "file", "an existing database (start one with `clutter-search db new PATH`)",
                            got="no such file")
    return path


def _cmd_add(args: argparse.Namespace) -> int:
    path = existing_db_path(args)
    db = add_object(path, args.name, args.images, args.angles, shape=args.shape, size_m=args.size,
                    distance_m=args.distance)
    print(f"added {args.name} ({len(args.images)} views) to {path}; {len(db)} objects")
    return 0


def _cmd_rename(args: argparse.Namespace) -> int:
    path = _db_path(args)
    db = rename_object(path, args.old, args.new)
    print(f"renamed {args.old} to {args.new} in {path}; {len(db)} objects")
    return 0


def _cmd_remove(args: argparse.Namespace) -> int:
    path = _db_path(args)
    entry = load_db(path, check_images=False).get(args.name)
    shipped = is_shipped_db(path)
    deletes = entry is not None and bool(entry.views) and not args.keep_images
    if (shipped or deletes) and entry is not None and not args.yes:
        action = f"remove {args.name} from {'the shipped database ' if shipped else ''}{path}"
        if deletes:
            action += f" and delete its {len(entry.views)} model image file(s)"
        if not _confirm(action):
            print(f"clutter-search db: nothing removed: to {action}, pass --yes (or answer y at a terminal)",
                  file=sys.stderr)
            return 1
    db = remove_object(path, args.name, delete_images=not args.keep_images)
    print(f"removed {args.name} from {path}; {len(db)} objects")
    return 0


def _confirm(action: str) -> bool:
    """Ask on the terminal whether to ``action``; False when stdin is not a terminal (a script passes --yes)."""
    if not sys.stdin.isatty():
        return False
    print(f"{action}? [y/N] ", end="", file=sys.stderr, flush=True)
    return sys.stdin.readline().strip().lower() in ("y", "yes")


def _cmd_build_sim(args: argparse.Namespace) -> int:
    from clutter_search.sim.objects import DATABASE_TYPES

    out = args.out if args.out is not None else _db_path(args)
    names = list(DATABASE_TYPES)
    kept: dict[str, ObjectEntry] = {}
    if args.only is not None:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = [n for n in names if n not in DATABASE_TYPES]
        if unknown or not names:
            raise ObjectDBError(out, "--only", f"simulated object types of the database: {', '.join(DATABASE_TYPES)}",
                                got=", ".join(unknown) or "none")
        kept = {e.name: e for e in load_db(out)} if out.exists() else {}
    width, height = args.resolution
    angles_deg = [360.0 * k / args.views for k in range(args.views)]
    # Render everything first: a failed render writes nothing.
    rendered = {name: _render_sim_views(out, name, angles_deg, (width, height), f"[{i:2d}/{len(names)}]")
                for i, name in enumerate(names, start=1)}
    n_bytes = 0
    built = {}
    for name, views in rendered.items():
        entry, size = _write_sim_entry(out.parent, name, angles_deg, views)
        built[name] = entry
        n_bytes += size
    # --only: the other entries stay exactly as they were, in their order; new ones go last
    order = [*kept, *(n for n in DATABASE_TYPES if n in built and n not in kept)] if kept else list(built)
    entries = [built.get(n) or kept[n] for n in order]
    save_db(ObjectDB(out, tuple(entries)))
    for entry in built.values():
        # views of a previous build at other angles: nothing refers to them any more
        keep = {f.name for v in entry.views for f in (v.image_path, v.mask_path) if f is not None}
        for old in (out.parent / MODELS_DIR / entry.name).glob("*.png"):
            if old.name not in keep and old.name.startswith(("view_", "mask_")):
                old.unlink()
    kept_note = f"; {len(entries) - len(built)} other entries as they were" if args.only is not None else ""
    print(f"wrote {out}: {len(entries)} objects, {sum(len(e.views) for e in built.values())} views rendered, "
          f"{n_bytes / 2**20:.1f} MiB of PNG{kept_note}")
    return 0


def _render_sim_views(out: Path, name: str, angles_deg: list[float], resolution: tuple[int, int],
                      counter: str) -> list:
    """(BGR view, silhouette mask) of simulated type ``name`` at each angle, at MODEL_DISTANCE_M."""
    from clutter_search.sim.camera import Bumblebee2Config
    from clutter_search.sim.models import render_model_silhouettes

    print(f"{counter} rendering {name}: {len(angles_deg)} views at {MODEL_DISTANCE_M:.1f} m, "
          f"{resolution[0]}x{resolution[1]}", file=sys.stderr, flush=True)
    camera = Bumblebee2Config().at_resolution(*resolution)
    views = render_model_silhouettes(name, angles_deg=angles_deg, distance_m=MODEL_DISTANCE_M,
                                       camera_config=camera)
    if len(views) != len(angles_deg):
        raise ObjectDBError(out, name, f"{len(angles_deg)} rendered views", got=str(len(views)))
    return views


def _write_png(path: Path, image) -> int:
    """Write ``image`` as PNG atomically; its size in bytes."""
    import cv2

    ok, png = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise OSError(f"cannot encode {path.name} as PNG")
    atomic_write(path, png.tobytes())
    return len(png)


def _write_sim_entry(folder: Path, name: str, angles_deg: list[float], views: list) -> tuple[ObjectEntry, int]:
    """Write one simulated type's view PNGs (and, texture-less, masks) under models/NAME; its entry and bytes.

    A texture-less entry's colour is the median of its object pixels over every view, as the views show it.
    """
    import numpy as np

    from clutter_search.sim.objects import DATABASE_TYPES

    obj = DATABASE_TYPES[name]
    model_dir = folder / MODELS_DIR / name
    model_dir.mkdir(parents=True, exist_ok=True)
    n_bytes = 0
    model_views = []
    for angle, (image, mask) in zip(angles_deg, views, strict=True):
        fname = view_filename(angle)
        n_bytes += _write_png(model_dir / fname, image)
        mask_path = None
        if obj.textureless:
            mask_path = model_dir / fname.replace("view_", "mask_", 1)
            n_bytes += _write_png(mask_path, mask)
        model_views.append(ModelView(float(angle), model_dir / fname, mask_path))
    color = None
    if obj.textureless:
        pixels = np.concatenate([image[mask > 0] for image, mask in views])
        color = tuple(int(v) for v in np.median(pixels, axis=0).round())
    return ObjectEntry(name, obj.shape, tuple(obj.size_m), tuple(model_views), MODEL_DISTANCE_M,
                       obj.textureless, color), n_bytes
