"""One pybullet physics client, wrapped once: ``Physics`` (no hand-spelled client ids).

Every pybullet function is reachable as a method of a ``Physics`` with the client id already
applied, the way ``pybullet_utils.bullet_client.BulletClient`` does it::

    phys = Physics(pb.DIRECT)
    body = phys.loadURDF(path, useFixedBase=True)
    phys.stepSimulation()
    js = phys.getJointStates(body, joints)
    phys.disconnect()

Unlike BulletClient, which builds a new ``functools.partial`` (after an ``inspect`` check) on
every attribute access, a function is bound once, on first use, and kept as an instance
attribute: later calls are one dict lookup and one partial call, as cheap as calling
pybullet directly (the sim's per-tick calls go through here). This is the only module that
names ``physicsClientId``. Constants (``pb.DIRECT``, ``pb.JOINT_FIXED``, ...) stay module
constants of pybullet; client-free math (``pb.getMatrixFromQuaternion``, ...) may be called
on the module as well.
"""

from __future__ import annotations

import functools
import os
from typing import Any

import pybullet as pb


class Physics:
    """A pybullet client: ``phys.fn(...)`` is ``pybullet.fn(..., physicsClientId=phys.id)``.

    ``Physics(mode)`` connects a new client (``pb.DIRECT`` or ``pb.GUI``);
    ``Physics.attach(id)`` wraps a client someone else connected (``disconnect`` still ends
    it). ``id`` is -1 once disconnected; calls then fail as pybullet's do for a bad id.
    """

    def __init__(self, mode: int = pb.DIRECT, *, client: int | None = None) -> None:
        cid = pb.connect(mode) if client is None else int(client)
        if cid < 0:
            raise RuntimeError("could not connect to pybullet")
        self.id = cid

    @classmethod
    def attach(cls, client: int) -> Physics:
        return cls(client=client)

    @property
    def connected(self) -> bool:
        return self.id >= 0

    def disconnect(self) -> None:
        """End the client (idempotent); forget every bound function (they name its id)."""
        cid = self.id
        self.__dict__.clear()
        self.id = -1
        if cid >= 0:
            pb.disconnect(physicsClientId=cid)

    def __getattr__(self, name: str) -> Any:
        """First use of a pybullet function: bind the client id and keep it on the instance."""
        if name.startswith("__") or name == "id":
            raise AttributeError(name)
        attr = getattr(pb, name)
        if not callable(attr) or isinstance(attr, type):
            return attr  # a constant or pb.error: as pybullet has it
        bound = functools.partial(attr, physicsClientId=self.id)
        self.__dict__[name] = bound
        return bound

    def __repr__(self) -> str:
        return f"Physics(id={self.id})"


def has_display() -> bool:
    """Whether pybullet's GUI can open here (an X or Wayland display)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
