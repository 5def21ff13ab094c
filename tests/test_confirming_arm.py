"""``--step``'s descriptions (confirming_arm.py): what the way in will be, before the arm moves."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clutter_search.confirming_arm import ConfirmingArm
from clutter_search.interfaces import ActionResult


class _RecordingArm:
    """Stands in for an arm: records what it was asked (the real arms are exercised in test_run_devices)."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    def remove(self, point_shelf, name, *, free_to_m=None):
        self.calls.append(f"remove {name}")
        return ActionResult(ok=True)


@pytest.mark.parametrize("free_to_m, says", [
    (None, "no map: the whole way into the shelf at touch speed"),
    (0.123, "fast for 12.3 cm into the shelf (known free along this line), then at touch speed (a turned approach"),
    (math.inf, "fast to the pre-touch pose (the whole way known free), then at touch speed"),
])
def test_the_way_in_is_described_as_the_arm_will_go(free_to_m, says):
    asked: list[str] = []
    arm = ConfirmingArm(_RecordingArm(), lambda text: asked.append(text) or True)
    arm.remove(np.array([0.3, 0.2, 0.1]), "tea_box", free_to_m=free_to_m)
    assert says in asked[0] and "inf" not in asked[0]
    assert arm.arm.calls == ["remove tea_box"]


def test_a_refusal_stops_before_the_arm_is_asked():
    arm = ConfirmingArm(_RecordingArm(), lambda text: False)
    with pytest.raises(KeyboardInterrupt, match="declined: next motion 1: remove tea_box"):
        arm.remove(np.array([0.3, 0.2, 0.1]), "tea_box", free_to_m=0.1)
    assert arm.arm.calls == []
