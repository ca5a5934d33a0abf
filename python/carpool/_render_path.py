"""The recent path of one rendered env, for the pictures of :class:`carpool.VectorEnv` and
:class:`carpool.LaneKeepingEnv`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from carpool._engine import RenderEngine
from carpool.errors import InputError


class _PathRecorder:
    """The recent path of one rendered env (a ring of CG positions), and its pictures.

    Only the rendered env is tracked, one pose read per reset/step; a new episode
    (episode step count going back, another road, or a jump) clears the path.
    """

    def __init__(self, core: RenderEngine, index: int, length: int, width: int, height: int, view_m: float) -> None:
        from collections import deque

        self.core = core
        self.length = int(length)
        self.size = (int(width), int(height))
        self.view_m = float(view_m)
        self._points: Any = deque(maxlen=max(self.length, 1))
        self._last: tuple[float, float, int, int] | None = None
        self.index = int(index)

    def set_index(self, index: int) -> None:
        n = self.core.num_envs
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= int(index) < n:
            raise InputError(f"render index must be an int in [0, {n}), got {index!r}")
        self.index = int(index)
        self.clear()

    def clear(self) -> None:
        self._points.clear()
        self._last = None

    def record(self) -> None:
        x, y, _yaw, _steer, vx, road, _s, step = self.core.vehicle_pose(self.index)
        last = self._last
        if last is not None:
            jump = max(10.0, 4.0 * abs(vx) * self.core.dt_s)
            if step < last[3] or road != last[2] or (x - last[0]) ** 2 + (y - last[1]) ** 2 > jump * jump:
                self._points.clear()
        self._last = (x, y, road, step)
        self._points.append((x, y))

    def frame(self, index: int | None = None) -> np.ndarray:
        w, h = self.size
        if index is None or int(index) == self.index:
            path = np.asarray(self._points, dtype=np.float64).reshape(-1, 2) if self.length > 0 else None
            return self.core.render(self.index, path, w, h, self.view_m)
        return self.core.render(int(index), None, w, h, self.view_m)
