"""Fault injection for the simulated devices (``--inject SPEC``): wrappers around an Arm and a StereoCamera.

A spec is ``DEVICE:KIND@WHEN``, several joined by commas:

- ``arm:KIND@stepN``: the arm raises ``ArmFault(code=KIND)`` instead of the
  N-th motion command (remove or push), which is the loop's step N (every
  step before the last commands one); the command is not passed on. Like a
  real UR after a stop, the fault latches: every later motion raises it
  again and is not passed on either; ``stop`` is.
- ``camera:KIND@frameN`` (or ``frameN-M``, ``frameN+`` for N and every later
  capture): the N-th capture of the episode (retakes count) times out or
  delivers a broken frame, which ``frame_check`` refuses.

:class:`FaultyArm` keeps a record of what it passed on (``sent``) and what
it refused after the fault (``refused``), so tests can show that nothing
moved after a fault.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from clutter_search.interfaces import ActionResult, Arm, ArmFault, CameraTimeout, StereoCamera, StereoFrame

logger = logging.getLogger(__name__)

#: Arm fault kinds -> the controller's words for them (the codes the UR driver raises).
ARM_FAULTS = {
    "protective_stop": "protective stop (injected)",
    "emergency_stop": "emergency stop (injected)",
    "safeguard_stop": "safeguard stop (injected)",
    "lost_connection": "lost connection to the controller (injected)",
}
#: Camera fault kinds -> what the injected capture delivers.
CAMERA_FAULTS = {
    "timeout": "no frame within the capture timeout",
    "corrupt": "a torn transfer: both views cut to half their height",
    "black": "both views all black",
    "mismatch": "the right view shifted down by a tenth of the height (the pair no longer fits its calibration)",
}
_UNITS = {"arm": "step", "camera": "frame"}
_SPEC = re.compile(r"(?P<device>\w+):(?P<kind>\w+)@(?P<unit>[a-z]+)(?P<first>\d+)(?:(?P<plus>\+)|-(?P<last>\d+))?")


def valid_specs() -> str:
    """The grammar and every valid device:kind, for help texts and errors."""
    arm = ", ".join(f"arm:{k}" for k in ARM_FAULTS)
    camera = ", ".join(f"camera:{k}" for k in CAMERA_FAULTS)
    return (f"DEVICE:KIND@WHEN, comma-separated: {arm} with @stepN (the N-th arm action); "
            f"{camera} with @frameN, @frameN-M or @frameN+ (the N-th capture, retakes included)")


@dataclass(frozen=True)
class InjectSpec:
    """One injected fault: ``kind`` of ``device`` at counts ``first``..``last`` (1-based, None: no end)."""

    device: str
    kind: str
    first: int
    last: int | None

    def fires(self, count: int) -> bool:
        return self.first <= count and (self.last is None or count <= self.last)

    def __str__(self) -> str:
        end = "" if self.last == self.first else "+" if self.last is None else f"-{self.last}"
        return f"{self.device}:{self.kind}@{_UNITS[self.device]}{self.first}{end}"


def parse_inject(text: str) -> tuple[InjectSpec, ...]:
    """``"arm:protective_stop@step3,camera:timeout@frame4"`` -> InjectSpecs; ValueError naming what is wrong."""
    specs = []
    for part in (p.strip() for p in text.split(",")):
        m = _SPEC.fullmatch(part)
        if m is None:
            raise ValueError(f"--inject {part!r}: expected {valid_specs()}")
        device, kind, unit = m["device"], m["kind"], m["unit"]
        kinds = {"arm": ARM_FAULTS, "camera": CAMERA_FAULTS}.get(device)
        if kinds is None or kind not in kinds:
            raise ValueError(f"--inject {part!r}: unknown fault {device}:{kind}; expected {valid_specs()}")
        if unit != _UNITS[device]:
            raise ValueError(f"--inject {part!r}: {device} faults count {_UNITS[device]}s, "
                             f"e.g. {device}:{kind}@{_UNITS[device]}3")
        first = int(m["first"])
        last = None if m["plus"] else int(m["last"]) if m["last"] else first
        if first < 1 or (last is not None and last < first):
            raise ValueError(f"--inject {part!r}: counts start at 1 and a range needs N <= M")
        if device == "arm" and last != first:
            raise ValueError(f"--inject {part!r}: an arm fault latches; give one step, e.g. arm:{kind}@step{first}")
        specs.append(InjectSpec(device, kind, first, last))
    return tuple(specs)


def parse_injects(texts: Iterable[str]) -> tuple[InjectSpec, ...]:
    """The specs of a repeated ``--inject`` option, in order."""
    return tuple(spec for text in texts for spec in parse_inject(text))


def _for(specs: Iterable[InjectSpec], device: str) -> tuple[InjectSpec, ...]:
    return tuple(s for s in specs if s.device == device)


class FaultyArm:
    """An Arm that faults as ``specs`` say (their ``arm`` ones) and passes everything else to ``arm``.

    sent: the calls passed on, in order (``home``, ``remove``, ``push``,
    ``stop``). refused: motion calls refused after the fault. fault: the
    latched ArmFault, or None.
    """

    def __init__(self, arm: Arm, specs: Iterable[InjectSpec]) -> None:
        self.arm = arm
        self.specs = _for(specs, "arm")
        self.actions = 0
        self.fault: ArmFault | None = None
        self.sent: list[str] = []
        self.refused: list[str] = []

    def _motion(self, name: str) -> None:
        """Count an action; raise the injected or latched fault instead of passing it on."""
        if self.fault is not None:
            self.refused.append(name)
            logger.error("arm %s commanded after the fault %s: refused, nothing sent", name, self.fault.code)
            raise self.fault
        self.actions += 1
        spec = next((s for s in self.specs if s.fires(self.actions)), None)
        if spec is not None:
            self.fault = ArmFault(f"{ARM_FAULTS[spec.kind]} at step {self.actions}", code=spec.kind)
            logger.warning("injecting %s instead of the %s of step %d", spec, name, self.actions)
            raise self.fault
        self.sent.append(name)

    def remove(self, point_shelf: np.ndarray, name: str, *, free_to_m: float | None = None) -> ActionResult:
        self._motion("remove")
        return self.arm.remove(point_shelf, name, free_to_m=free_to_m)

    def push(self, contact_shelf: np.ndarray, direction_shelf: np.ndarray, distance_m: float, *,
             free_to_m: float | None = None) -> ActionResult:
        self._motion("push")
        return self.arm.push(contact_shelf, direction_shelf, distance_m, free_to_m=free_to_m)

    def home(self) -> None:
        if self.fault is not None:
            self.refused.append("home")
            raise self.fault
        self.sent.append("home")
        self.arm.home()

    def stop(self) -> None:
        self.sent.append("stop")
        self.arm.stop()

    def __getattr__(self, name: str) -> Any:
        # config, close, ...: the wrapped arm's (not while unpickling, before ``arm`` is set)
        if name == "arm":
            raise AttributeError(name)
        return getattr(self.arm, name)


def broken_frame(frame: StereoFrame, kind: str) -> StereoFrame:
    """``frame`` broken the way camera fault ``kind`` (not ``timeout``) describes (CAMERA_FAULTS)."""
    left, right = np.asarray(frame.left), np.asarray(frame.right)
    height = left.shape[0]
    if kind == "corrupt":
        left, right = left[: height // 2], right[: height // 2]
    elif kind == "black":
        left, right = np.zeros_like(left), np.zeros_like(right)
    elif kind == "mismatch":
        right = np.roll(right, height // 10, axis=0)
    else:
        broken = ", ".join(k for k in CAMERA_FAULTS if k != "timeout")
        raise ValueError(f"camera fault {kind!r}: expected one of {broken}")
    return StereoFrame(left=left, right=right, stamp_s=frame.stamp_s, rectified=frame.rectified)


class FaultyCamera:
    """A StereoCamera whose captures fail as ``specs`` say (their ``camera`` ones); ``captures`` counts them."""

    def __init__(self, camera: StereoCamera, specs: Iterable[InjectSpec]) -> None:
        self.camera = camera
        self.specs = _for(specs, "camera")
        self.captures = 0
        self.injected: list[str] = []

    @property
    def calibration(self):
        return self.camera.calibration

    def capture(self) -> StereoFrame:
        self.captures += 1
        spec = next((s for s in self.specs if s.fires(self.captures)), None)
        if spec is None:
            return self.camera.capture()
        self.injected.append(f"{spec.kind}@frame{self.captures}")
        logger.warning("injecting %s at capture %d", spec, self.captures)
        if spec.kind == "timeout":
            raise CameraTimeout(f"{CAMERA_FAULTS['timeout']} (injected at capture {self.captures})")
        return broken_frame(self.camera.capture(), spec.kind)

    def __getattr__(self, name: str) -> Any:
        if name == "camera":
            raise AttributeError(name)
        return getattr(self.camera, name)


def wrap_devices(camera: StereoCamera, arm: Arm, specs: Iterable[InjectSpec]) -> tuple[StereoCamera, Arm]:
    """The devices with ``specs`` injected (each unchanged when no spec names it)."""
    specs = tuple(specs)
    if _for(specs, "camera"):
        camera = FaultyCamera(camera, specs)
    if _for(specs, "arm"):
        arm = FaultyArm(arm, specs)
    return camera, arm


def never_fired(camera: StereoCamera, arm: Arm, specs: Iterable[InjectSpec]) -> list[InjectSpec]:
    """The specs of ``specs`` whose first step or frame the devices from :func:`wrap_devices` never reached.

    Counted over the whole episode (a resumed one's counts go on), so a spec
    that fired before an interruption is not named.
    """
    reached = {"arm": getattr(arm, "actions", 0), "camera": getattr(camera, "captures", 0)}
    return [s for s in specs if reached[s.device] < s.first]
