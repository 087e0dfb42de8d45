"""Where a carried object should be: fixed in the hand from the grasp until the gripper opens.

While the executor carries an object (``lifting``, ``placing``) the back end's estimate of it
is stale and the camera sees it in the hand, partly hidden. The front end still needs a prior
where the object will be when it is set down: without one, the placed object must be found by a
whole-frame search, whose gates ask for as many points as a first detection (a small object at
the far end of the table shows fewer). The grasp fixes the object in the hand,
``T_ho = T_bh(q_grasp)^-1 T_bo``, so while the fingers stay closed the object is at
``T_bh(q) T_ho``; when the gripper opens (its width grows past the width at the grasp plus a
tolerance) the prediction stays where the hand released it. Pure numpy, one lock (joint states
arrive on another thread than depth frames).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from estimator.frontend.self_filter import panda_fk
from messages.se3 import inv as inv_T

__all__ = ["HeldObjects", "OPEN_TOLERANCE_M"]

#: the gripper counts as opened when its width exceeds the width at the grasp by more than this
OPEN_TOLERANCE_M = 0.003


@dataclass
class _Held:
    T_ho: np.ndarray
    width_m: float
    T_bo: np.ndarray
    released: bool = False


class HeldObjects:
    """Predicted poses of carried objects from the arm's joint states (``T_b_link0``: the base)."""

    def __init__(self, T_b_link0: np.ndarray | None = None, open_tolerance_m: float = OPEN_TOLERANCE_M):
        self._T_b_link0 = None if T_b_link0 is None else np.asarray(T_b_link0, dtype=float)
        self._tol = float(open_tolerance_m)
        self._held: dict[str, _Held] = {}
        self._lock = threading.Lock()

    def _tcp(self, q: np.ndarray, width_m: float) -> np.ndarray:
        return panda_fk(q, 0.5 * width_m, self._T_b_link0)["tcp"]

    def grasped(self, object_id: str, T_bo: np.ndarray, q: np.ndarray, width_m: float) -> None:
        """The object at ``T_bo`` is in the hand at joints ``q`` with the fingers at ``width_m``."""
        T_bo = np.asarray(T_bo, dtype=float)
        if T_bo.shape != (4, 4) or not np.all(np.isfinite(T_bo)) or not np.isfinite(width_m):
            raise ValueError(f"grasped({object_id!r}): T_bo must be a finite 4x4 and the width finite")
        T_ho = inv_T(self._tcp(q, width_m)) @ T_bo
        with self._lock:
            self._held[object_id] = _Held(T_ho, float(width_m), T_bo.copy())

    def update(self, q: np.ndarray, width_m: float) -> None:
        """A joint state: every object still held moves with the hand; an opened gripper releases."""
        with self._lock:
            held = [h for h in self._held.values() if not h.released]
            if not held:
                return
            T_bh = self._tcp(q, width_m)
            for h in held:
                if width_m > h.width_m + self._tol:
                    h.released = True
                else:
                    h.T_bo = T_bh @ h.T_ho

    def predicted(self, object_id: str) -> np.ndarray | None:
        """Where the object is (in the hand) or was released; None if it was never grasped."""
        with self._lock:
            h = self._held.get(object_id)
            return None if h is None else h.T_bo.copy()

    def released(self, object_id: str) -> bool:
        with self._lock:
            h = self._held.get(object_id)
            return h is not None and h.released

    def forget(self, object_id: str) -> None:
        """The object was observed where it lies: the prediction has served."""
        with self._lock:
            self._held.pop(object_id, None)

    def __contains__(self, object_id: str) -> bool:
        with self._lock:
            return object_id in self._held
