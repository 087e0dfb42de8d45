"""The back-end node in-process over loopback Zenoh: PoseObservation in, ObjectEstimate out,
the estimate queryable for late joiners, executor states that stop/restart fusion, the
symmetry declared by the observations, clean stop.

``estimator.backend.node.run`` runs in a thread with its own Node (the listener); a second
Node plays the front end / executor / sim clock. Scene as in tests/unit/test_backend_core.py.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator

import numpy as np
import pytest
from scipy.stats import chi2

from estimator.backend.config import BackendConfig
from estimator.backend.core import FusionCore
from estimator.backend.obs_log import observation_input
from messages import codec
from messages.objects import load_object_model
from messages.se3 import inv, log_se3, make_T, pose_error, rot_z
from messages.types import Clock, ObjectEstimate, PoseObservation, Symmetry
from runtime.node import Node
from tests.support.backend_driver import PROBE, T_BO_MOVED, Driver, query, running_backend, status
from tests.support.observation_stream import BOX_SYMMETRY, OBJ, T_BO, observation
from tests.support.zenoh_helpers import (
    connector_settings,
    publish_until,
    wait_for,
)

pytestmark = pytest.mark.integration


@contextlib.contextmanager
def late_joiner(be: Node) -> Iterator[Node]:
    """A node (its own Zenoh session) that joins only now, connecting to the back end's listener."""
    port = int(be.settings.listen[0].rsplit(":", 1)[1])
    late = Node("late_joiner", connector_settings(port))
    try:
        # a fresh session learns the back end's queryable in a moment: ask until it answers
        assert wait_for(lambda: len(query(late, "*")) > 0, poll_s=0.1), "the queryable never answered"
        yield late
    finally:
        late.close()


def nees(e: ObjectEstimate, T_true: np.ndarray) -> float:
    xi = log_se3(inv(e.T_bo) @ T_true)
    return float(xi @ np.linalg.solve(e.cov_bo, xi))


def test_backend_fuses_observations_publishes_and_answers_queries():
    rng = np.random.default_rng(5)
    with running_backend(BackendConfig(republish_period_s=0)) as (be, drv, result):
        d = Driver(drv)
        d.wait_routes(rng)
        assert publish_until(lambda: d.clock.put(Clock(0.0)), lambda: be.clock.now() is not None)
        n_obs = 30
        sent = []
        for k in range(n_obs):
            t = 0.1 * (k + 1)
            d.clock.put(Clock(t))
            o = observation(rng, t)
            sent.append(o)
            d.obs.put(o)
        assert wait_for(lambda: len(d.of(OBJ)) >= n_obs, timeout_s=10.0), len(d.of(OBJ))
        ests = d.of(OBJ)
        assert len(ests) == n_obs  # one estimate per observation, accepted or not
        assert [e.stamp_s for e in ests] == sorted(e.stamp_s for e in ests)
        last = ests[-1]
        assert last.observations_fused + last.observations_rejected == n_obs
        assert last.observations_rejected <= 2 and last.epoch == 0
        assert last.cov_bo is not None and last.status_reason == ""
        e_t, e_r = pose_error(last.T_bo, T_BO, list(load_object_model(OBJ).symmetries))
        assert e_t < 1.5e-3 and e_r < 1e-2
        assert nees(last, T_BO) < chi2.ppf(0.999, 6)
        # Converging: the covariance shrinks from the 1st to the last estimate.
        assert np.trace(ests[0].cov_bo[3:, 3:]) > 5 * np.trace(last.cov_bo[3:, 3:])
        # The symmetry comes from the observations' declaration, and goes out with the estimate.
        assert all(e.symmetry.kind == "discrete" and len(e.symmetry.transforms) == 3 for e in ests)
        for S, R in zip(last.symmetry.transforms, BOX_SYMMETRY.transforms, strict=True):
            np.testing.assert_allclose(S, R, atol=1e-12)
        # The node is thin: the same decoded observations through FusionCore (given no
        # symmetries: they come with each observation) give the same.
        core = FusionCore(BackendConfig())
        for o in sent:
            r = core.add_observation(observation_input(codec.decode(PoseObservation, codec.encode(o))))
        np.testing.assert_allclose(last.T_bo, r.estimate.T_bo, atol=1e-9)
        np.testing.assert_allclose(last.cov_bo, r.estimate.cov_bo, rtol=1e-6, atol=1e-13)
        # Late joiner: a session that did not exist while the estimates were published gets
        # the current estimate through the queryable, of every object or of one by id.
        with late_joiner(be) as late:
            everything = {e.object_id: e for e in query(late, "*")}
            assert set(everything) == {OBJ, PROBE}
            q = everything[OBJ]
            np.testing.assert_allclose(q.T_bo, last.T_bo, atol=1e-12)
            np.testing.assert_allclose(q.cov_bo, last.cov_bo, rtol=1e-9, atol=1e-15)
            assert q.observations_fused == last.observations_fused and q.stamp_s == last.stamp_s
            assert q.epoch == last.epoch and q.symmetry.kind == "discrete"
            one = query(late, OBJ)
            assert [e.object_id for e in one] == [OBJ]
            np.testing.assert_allclose(one[0].T_bo, last.T_bo, atol=1e-12)
            assert query(late, "box_z") == []
        assert be.counters["observations_fused"] + be.counters["observations_rejected"] >= n_obs
        assert be.counters["rejected/estimator/observations"] == 0
        assert be.counters["callback_errors/estimator/observations"] == 0
        assert "error" not in result
    assert result.get("rc") == 0 and not result["alive_after_stop"]


def test_executor_moving_state_pauses_fusion_and_opens_a_new_epoch():
    rng = np.random.default_rng(6)
    cfg = BackendConfig(republish_period_s=0)
    moving = cfg.moving_states[0]
    with running_backend(cfg) as (be, drv, result):
        d = Driver(drv)
        d.wait_routes(rng)
        for k in range(10):
            d.obs.put(observation(rng, 0.1 * (k + 1)))
        assert wait_for(lambda: len(d.of(OBJ)) >= 10)
        assert d.of(OBJ)[-1].epoch == 0
        assert publish_until(
            lambda: d.status.put(status(1.1, moving)),
            lambda: be.counters["received/executor/status"] >= 1,
        )
        # While the object is carried: observations (of wherever it is) are not fused.
        n_before = be.counters["observations_rejected"]
        assert publish_until(
            lambda: d.obs.put(observation(rng, 1.2, T_BO_MOVED)),
            lambda: be.counters["observations_rejected"] > n_before,
        )
        n_moving = be.counters["observations_rejected"] - n_before
        assert wait_for(lambda: len(d.of(OBJ)) >= 10 + n_moving)
        n = len(d.of(OBJ))
        n_status = be.counters["received/executor/status"]
        d.status.put(status(2.0, "idle"))
        assert wait_for(lambda: be.counters["received/executor/status"] > n_status)
        d.obs.put(observation(rng, 1.9, T_BO_MOVED))  # taken before the object was put down
        for k in range(12):
            d.obs.put(observation(rng, 2.0 + 0.1 * k, T_BO_MOVED))
        assert wait_for(lambda: len(d.of(OBJ)) >= n + 13)
        after = d.of(OBJ)[n:]
        assert after[0].epoch == 0  # the stale one was rejected
        assert all(e.epoch == 1 for e in after[1:])
        last = after[-1]
        assert last.observations_fused == 12
        e_t, e_r = pose_error(last.T_bo, T_BO_MOVED, list(load_object_model(OBJ).symmetries))
        assert e_t < 2e-3 and e_r < 1e-2
        assert "error" not in result
    assert result.get("rc") == 0 and not result["alive_after_stop"]


def test_backend_republishes_on_sim_time_and_stops_while_waiting_for_the_clock():
    rng = np.random.default_rng(7)
    with running_backend(BackendConfig(republish_period_s=0.5)) as (be, drv, result):
        d = Driver(drv)
        d.wait_routes(rng)
        assert publish_until(lambda: d.clock.put(Clock(0.0)), lambda: be.clock.now() is not None)
        d.obs.put(observation(rng, 0.1))
        assert wait_for(lambda: len(d.of(OBJ)) >= 1)
        n = len(d.of(OBJ))
        # Sim time advances 2 s: about 4 republications of every object, with no new data.
        for k in range(1, 41):
            d.clock.put(Clock(0.05 * k))
            if k % 10 == 0:
                t_k = 0.05 * k
                wait_for(lambda t_k=t_k: be.clock.now() >= t_k - 1e-9, timeout_s=2.0)
        assert wait_for(lambda: len(d.of(OBJ)) >= n + 3)
        assert all(e.observations_fused == 1 for e in d.of(OBJ))
        assert len(d.of(OBJ)) - n <= 5
    assert result.get("rc") == 0 and not result["alive_after_stop"]


def test_newest_symmetry_declaration_is_used_and_a_change_is_logged_once(caplog):
    rng = np.random.default_rng(8)
    obj = "cyl_x"
    turned = Symmetry("discrete", (make_T(rot_z(np.pi), (0.0, 0.0, 0.0)),))
    with caplog.at_level(logging.WARNING, logger="estimator.backend.node"):
        with running_backend(BackendConfig(republish_period_s=0)) as (be, drv, result):
            d = Driver(drv)
            d.wait_routes(rng)
            for k, sym in enumerate([Symmetry()] * 3 + [turned] * 3 + [Symmetry()] * 2 + [turned]):
                d.obs.put(observation(rng, 0.1 * (k + 1), object_id=obj, symmetry=sym))
            assert wait_for(lambda: len(d.of(obj)) >= 9)
            kinds = [e.symmetry.kind for e in d.of(obj)]
            assert kinds == ["none"] * 3 + ["discrete"] * 3 + ["none"] * 2 + ["discrete"]
            np.testing.assert_allclose(d.of(obj)[-1].symmetry.transforms[0], turned.transforms[0], atol=1e-12)
            assert be.counters["symmetry_changes"] == 3
            assert "error" not in result
    warned = [r for r in caplog.records if "symmetry declaration changed" in r.getMessage()]
    assert len(warned) == 1 and obj in warned[0].getMessage()
