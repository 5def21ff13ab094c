"""docs/hardware.md documents every device config field, and every section the code points at exists."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from clutter_search.approach_plan import ApproachSettings
from hardware import readiness
from hardware.bumblebee2 import BB2CaptureConfig
from hardware.ur_config import SafetyEnvelope, URArmConfig

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "hardware.md"


def _table_rows() -> dict[str, list[str]]:
    """First-column name -> the row's cells, for every table row whose first cell is a `name`."""
    rows = {}
    for line in DOC.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and re.fullmatch(r"`[\w.]+`", cells[0]):
            rows[cells[0].strip("`")] = cells
    return rows


def _slug(heading: str) -> str:
    """GitHub's anchor of a markdown heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


@pytest.mark.parametrize("config, prefix", [(URArmConfig, ""), (SafetyEnvelope, ""), (ApproachSettings, "approach."),
                                            (BB2CaptureConfig, "")], ids=lambda c: getattr(c, "__name__", c))
def test_every_config_field_has_a_row_with_its_default(config, prefix):
    rows = _table_rows()
    defaults = config()
    missing = [prefix + f.name for f in dataclasses.fields(config) if prefix + f.name not in rows]
    assert not missing, f"docs/hardware.md: add table rows (field, default, unit, meaning) for {missing}"
    for f in dataclasses.fields(config):
        value, cells = getattr(defaults, f.name), rows[prefix + f.name]
        assert len(cells) == 4 and all(cells), f"{f.name}: expected | field | default | unit | meaning |"
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            assert float(cells[1]) == pytest.approx(value), f"{f.name}: the table says {cells[1]}, the code {value}"


def test_every_section_the_code_and_the_doc_point_at_exists():
    text = DOC.read_text()
    anchors = {_slug(line.lstrip("#")) for line in text.splitlines() if line.startswith("#")}
    messages = [v for v in vars(readiness).values() if isinstance(v, str) and readiness.DOC in v]
    cited = {m.group(1) for m in re.finditer(r"docs/hardware\.md#([\w\-]+)", "\n".join(messages))}
    assert len(cited) == 5  # the readiness messages each point at their section
    for path in [*ROOT.glob("clutter_search/**/*.py"), *ROOT.glob("hardware/**/*.py")]:
        cited |= set(re.findall(r"docs/hardware\.md#([\w\-]+)", path.read_text()))
    cited |= set(re.findall(r"\]\(#([\w\-]+)\)", text))
    assert cited - anchors == set()
