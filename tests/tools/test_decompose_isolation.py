"""The native decomposers run in a spawned worker: a crash of the native code (CoACD segfaulted on
a repaired random_urdfs mesh) is a retry with other settings, then V-HACD, then a clear error."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from tests.support.meshes import U_XY
from tools.objects import ObjectInputError
from tools.objects import decompose as D
from tools.objects import shapes as S


def test_a_worker_that_dies_is_an_error_and_the_next_call_gets_a_fresh_worker():
    with D._Isolated() as worker:
        with pytest.raises(D.DecompositionError, match="native crash"):
            worker.run(os.abort)
        assert worker.run(abs, -3) == 3


def test_a_worker_that_times_out_is_ended_not_left_running():
    """A decomposition that takes too long: an error, and its worker process is gone (not left
    taking a core beside the next attempt), and the next call gets a fresh worker."""
    with D._Isolated() as worker:
        worker.run(abs, -1)  # the worker is up
        (proc,) = worker._pool._processes.values()
        with pytest.raises(D.DecompositionError, match="no result within 1 s"):
            worker.run(time.sleep, 60.0, timeout_s=1.0)
        proc.join(10.0)
        assert not proc.is_alive()
        assert worker.run(abs, -3) == 3


class _Worker:
    """A stand-in for the isolated worker: the first ``fail`` calls die, then it runs in process."""

    def __init__(self, fail: int) -> None:
        self.fail, self.calls = fail, []

    def run(self, fn, *args):
        self.calls.append(fn)
        if len(self.calls) <= self.fail:
            raise D.DecompositionError("the worker died (native crash)")
        return fn(*args)


def _u_bracket():
    return S.extrude_polygon(U_XY, 0.03)


def test_fallbacks_in_order_and_every_part_convex():
    V, F = _u_bracket()
    V = np.asarray(V, float) - np.asarray(V, float).mean(axis=0)
    for fail, used in ((0, D._coacd_raw), (1, D._coacd_raw), (2, D._vhacd_raw)):
        w = _Worker(fail)
        parts = D._decompose_piece(w, V, np.asarray(F), D.DecompositionConfig())
        assert w.calls[-1] is used and len(w.calls) == fail + 1
        assert len(parts) >= 2 and all(D.is_convex(*p) for p in parts)
        # the parts cover the bracket's volume (no large piece lost)
        vol = sum(D._signed_volume(*p) for p in parts)
        assert vol >= 0.95 * D._signed_volume(V, np.asarray(F))


def test_all_attempts_failing_is_an_object_input_error_naming_each():
    V, F = _u_bracket()
    with pytest.raises(ObjectInputError, match="CoACD: the worker died.*V-HACD: the worker died"):
        D._decompose_piece(_Worker(3), np.asarray(V, float), np.asarray(F), D.DecompositionConfig())
