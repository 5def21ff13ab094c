"""The layers of docs/architecture.md, checked on every import statement (lazy ones inside functions too).

interfaces <- core <- {planners, hardware, clutter_search.sim} <- composition (wiring, cli, evaluation).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("clutter_search", "planners", "hardware")
COMPOSITION = ("clutter_search.wiring", "clutter_search.cli", "clutter_search.evaluation")
SIM = "clutter_search.sim"

#: layer -> packages/modules it must not import
FORBIDDEN: dict[str, tuple[str, ...]] = {
    "interfaces": ("clutter_search", "planners", "hardware"),
    "core": ("planners", "hardware", SIM, *COMPOSITION),
    "planners": ("hardware", SIM, *COMPOSITION),
    "hardware": ("planners", SIM, *COMPOSITION),
    "sim": ("planners", "hardware", *COMPOSITION),
    "composition": (),
}


def layer_of(module: str) -> str:
    """The layer of a dotted module name of this project."""
    if module == "clutter_search.interfaces":
        return "interfaces"
    if any(module == c or module.startswith(c + ".") for c in COMPOSITION):
        return "composition"
    if module == SIM or module.startswith(SIM + "."):
        return "sim"
    top = module.split(".")[0]
    return "core" if top == "clutter_search" else top


def imported_modules(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, dotted name) of every module ``source`` imports, relative imports resolved."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = module.split(".")
                base = parts if is_package else parts[:-1]
                base = base[: len(base) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.append((node.lineno, name))
            # ``from clutter_search import sim`` imports the subpackage itself.
            out += [(node.lineno, f"{name}.{alias.name}") for alias in node.names]
    return out


def violations(source: str, module: str, is_package: bool = False) -> list[str]:
    """The imports in ``source`` (of ``module``) that break its layer's rule."""
    forbidden = FORBIDDEN[layer_of(module)]
    return [f"{module}:{line} imports {name}" for line, name in imported_modules(source, module, is_package)
            if name != module and any(name == f or name.startswith(f + ".") for f in forbidden)]


def project_modules() -> list[tuple[str, Path]]:
    mods = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods.append((".".join(parts), path))
    return mods


def test_every_module_keeps_its_layer():
    bad = []
    for module, path in project_modules():
        bad += violations(path.read_text(encoding="utf-8"), module, path.name == "__init__.py")
    assert not bad, "layer violations (see docs/architecture.md):\n" + "\n".join(bad)


@pytest.mark.parametrize("module, source", [
    ("clutter_search.search", "import planners\n"),
    ("clutter_search.gridmap", "def f():\n    from clutter_search.sim import SimWorld\n"),
    ("clutter_search.report", "from clutter_search import wiring\n"),
    ("clutter_search.interfaces", "from clutter_search.episode_log import EpisodeLog\n"),
    ("planners.common", "from hardware.ur_arm import URArm\n"),
    ("hardware.ur_arm", "from clutter_search.sim.arm import SimArm\n"),
    ("clutter_search.sim.world", "from planners import PLANNERS\n"),
    ("clutter_search.sim.arm", "from ..cli import main\n"),
])
def test_the_check_catches_a_violation(module, source):
    assert violations(source, module)


@pytest.mark.parametrize("module, source", [
    ("clutter_search.search", "from clutter_search.interfaces import Remove\nfrom . import tracking\n"),
    ("planners.optimal", "from clutter_search.interfaces import SearchState\n"),
    ("clutter_search.sim.arm", "from clutter_search.kinematics import ik\n"),
    ("clutter_search.wiring", "import planners, hardware\nfrom clutter_search.sim import SimWorld\n"),
])
def test_the_check_allows_what_the_layers_allow(module, source):
    assert not violations(source, module)
