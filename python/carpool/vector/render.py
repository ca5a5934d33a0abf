"""The pictures of :class:`carpool.VectorEnv` and :class:`carpool.LaneKeepingEnv`: the
recent path of the rendered env, every env's frame as Gymnasium's vector envs return
them, and a mosaic of several.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, overload

import numpy as np

from carpool.engine import RenderEngine
from carpool.errors import InputError


class PathRecorder:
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


class RenderFrames(Sequence[np.ndarray]):
    """The frames of every env of a :class:`carpool.VectorEnv`, as Gymnasium's vector
    envs return them from ``render()``: frame ``i`` is env ``i``'s picture (uint8
    (H, W, 3)), the :attr:`~carpool.VectorEnv.render_index` env's with its recent path.

    Lazy: a frame is drawn when it is indexed (so ``frames[0]`` of 4096 envs draws one),
    at the state of the env at that moment; ``np.asarray(frames)`` draws them all into one
    (N, H, W, 3) array. Gymnasium's vector ``HumanRendering`` and ``RecordVideo`` take it
    as they take a tuple of frames.
    """

    def __init__(self, recorder: PathRecorder) -> None:
        self._recorder = recorder

    def __len__(self) -> int:
        return int(self._recorder.core.num_envs)

    @overload
    def __getitem__(self, index: int) -> np.ndarray: ...
    @overload
    def __getitem__(self, index: slice) -> list[np.ndarray]: ...
    def __getitem__(self, index: int | slice) -> np.ndarray | list[np.ndarray]:
        if isinstance(index, slice):
            return [self._recorder.frame(i) for i in range(*index.indices(len(self)))]
        n = len(self)
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not -n <= int(index) < n:
            raise IndexError(f"frame index must be an int in [-{n}, {n}), got {index!r}")
        return self._recorder.frame(int(index) % n)

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> np.ndarray:
        w, h = self._recorder.size
        out = np.empty((len(self), h, w, 3), np.uint8)
        for i in range(len(self)):
            out[i] = self._recorder.frame(i)
        return out if dtype is None else out.astype(dtype, copy=False)


def mosaic(frames: Sequence[np.ndarray], cols: int | None = None) -> np.ndarray:
    """``frames`` (each uint8 (H, W, 3), all one size) tiled row by row into one picture
    of ``cols`` columns (default: the smallest square grid), black where the last row is
    short."""
    if len(frames) == 0:
        raise InputError("a mosaic needs at least one frame")
    n = len(frames)
    cols = math.ceil(math.sqrt(n)) if cols is None else cols
    if isinstance(cols, bool) or not isinstance(cols, (int, np.integer)) or cols < 1:
        raise InputError(f"mosaic cols must be an int >= 1, got {cols!r}")
    cols = min(int(cols), n)
    rows = math.ceil(n / cols)
    h, w, c = frames[0].shape
    out = np.zeros((rows * h, cols * w, c), np.uint8)
    for k in range(n):
        r, q = divmod(k, cols)
        out[r * h : (r + 1) * h, q * w : (q + 1) * w] = frames[k]
    return out
