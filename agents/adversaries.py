"""Adversarial operators: they try to leave ``P_a``. The safety campaign drives the filter with them."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .base import HeldStick, ScriptedOperator, register_operator

__all__ = ["WallPusher", "BangBang", "VelocityPusher"]


def _full_stick(direction: NDArray) -> NDArray:
    """Scale ``direction`` to the stick's boundary (infinity-norm 1)."""
    mx = np.max(np.abs(direction))
    return direction / mx if mx > 0 else np.zeros_like(direction)


class WallPusher(ScriptedOperator):
    """Full stick toward the nearest wall: along the outward normal of the row closest to ``p``
    (the outer rows and every obstacle face the point is outside of)."""

    name = "wall_pusher"

    def act(self, obs: NDArray) -> NDArray:
        rows = self.set.rows
        return _full_stick(rows.S[rows.nearest_face(obs[: self.n])])


class BangBang(HeldStick):
    """Random bang-bang stick: each axis ``±1``, redrawn after a random hold of 0.1 to 1 s."""

    name = "bang_bang"

    def draw(self) -> NDArray:
        return self.rng.choice([-1.0, 1.0], size=self.n)


class VelocityPusher(ScriptedOperator):
    """Full stick along the current velocity (or a random direction when at rest): it feeds
    energy into whatever motion there is."""

    name = "velocity_pusher"

    def __init__(self, env: Any, seed: int | None = None) -> None:
        super().__init__(env, seed)
        self._dir = _full_stick(self.rng.normal(size=self.n))

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._dir = _full_stick(self.rng.normal(size=self.n))

    def act(self, obs: NDArray) -> NDArray:
        v = obs[self.n : 2 * self.n]
        if np.linalg.norm(v) > 1e-3:
            self._dir = _full_stick(v)
        return self._dir.copy()


register_operator("wall_pusher", WallPusher)
register_operator("bang_bang", BangBang)
register_operator("velocity_pusher", VelocityPusher)
