"""matplotlib for the project's pictures: headless (Agg), figures written atomically.

Used by the step's top view (``top_view``), the episode's pictures
(``episode_picture``) and a sweep's plots (``evaluation.plots``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from clutter_search.atomic_io import atomic_path


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (no display on servers and CI; chosen before pyplot is imported)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, **savefig: Any) -> Path:
    """Write fig as a PNG at path atomically, close it, return the path; savefig: ``Figure.savefig`` options."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", **savefig)
    pyplot().close(fig)
    return path
