"""What the simulated arm touched during one action, named by the world's instance keys."""

from __future__ import annotations

import logging

import pybullet as p

logger = logging.getLogger(__name__)


class ContactLog:
    """The bodies the arm (and the object it carries) touched since :meth:`reset`.

    client: pybullet client id. arm_body: the arm's body id. world: optional
    SimWorld (or anything with ``instance_keys``, ``body_id`` and optionally
    ``key_of_body``, ``in_shelf``), used to name bodies by instance key and to
    leave out objects already out of the shelf. ``fixtures``: the arm's own
    bodies (the drop tray) by name; touching them is no collision. Per
    action: ``handled`` is the body the action means to move (left out of the
    report); while ``held`` is set, that body's contacts count as the arm's.
    """

    def __init__(self, client: int, arm_body: int, world=None) -> None:
        self.client = client
        self.arm_body = arm_body
        self._world = world
        self.fixtures: dict[int, str] = {}
        self.reset()

    def reset(self) -> None:
        """Forget the contacts of the previous action."""
        self.touched: set[int] = set()
        self.outside_shelf: set[int] = set()
        self.handled: int | None = None
        self.held: int | None = None

    def record(self, sim_time_s: float) -> None:
        """Note the bodies in contact now (called after every physics step; sim_time_s for the log)."""
        points = list(p.getContactPoints(bodyA=self.arm_body, physicsClientId=self.client))
        if self.held is not None:
            points += p.getContactPoints(bodyA=self.held, physicsClientId=self.client)
        for cp in points:
            if cp[8] < 1e-3 and cp[2] != self.arm_body and cp[2] not in self.touched:
                self.touched.add(cp[2])
                if not self._in_shelf(cp[2]):
                    self.outside_shelf.add(cp[2])
                logger.debug("t=%.3f contact %s link %d with %s", sim_time_s, cp[1], cp[3], self.body_name(cp[2]))

    def names(self) -> list[str]:
        """Sorted names of the bodies touched that count as collisions."""
        # the tray is the arm's own fixture, and objects already out of the shelf (dropped
        # ones in the tray) are no longer part of the scene: touching them is not a collision
        skip = {self.handled, *self.fixtures} | self.outside_shelf
        return sorted({self.body_name(b) for b in self.touched if b not in skip})

    def _in_shelf(self, body: int) -> bool:
        """Whether body is a world object inside the shelf (True for bodies the world cannot tell)."""
        in_shelf = getattr(self._world, "in_shelf", None)
        if in_shelf is None:
            return True
        name = self.body_name(body)
        if name not in set(self._world.instance_keys()):
            return True
        return bool(in_shelf(name))

    def body_name(self, body: int) -> str:
        """The instance key of a world object, a fixture's name, pybullet's body name or ``body<id>``."""
        if body in self.fixtures:
            return self.fixtures[body]
        if self._world is not None:
            key_of_body = getattr(self._world, "key_of_body", None)
            if key_of_body is not None:
                key = key_of_body(body)
                if key is not None:
                    return key
            for key in self._world.instance_keys():
                if self._world.body_id(key) == body:
                    return key
        try:
            info = p.getBodyInfo(body, physicsClientId=self.client)
            name = (info[1] or info[0]).decode()
        except p.error:
            name = ""
        return name or f"body{body}"
