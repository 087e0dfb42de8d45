"""An object no frame has observed for ``lost_after_s`` is republished as lost, and again as
itself once it is seen; not while the executor moves it."""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np
import pytest

from estimator.backend.config import BackendConfig
from estimator.backend.core import FusionCore
from estimator.backend.node import _Backend
from estimator.backend.obs_log import LoggedCore
from estimator.backend.synthetic import make_stream


class _Node:
    def __init__(self):
        self.counters: Counter = Counter()

    def publisher(self, topic, cls):
        return None

    def count(self, what, n=1):
        self.counters[what] += n
        return self.counters[what]


def test_an_object_unseen_for_lost_after_s_is_republished_lost():
    cfg = BackendConfig(lost_after_s=10.0)
    node = _Node()
    be = _Backend(cfg, node, LoggedCore(FusionCore(cfg)))
    for i, oid in enumerate(("box_a", "duck")):
        for o in make_stream(np.random.default_rng(i), 5, 0.0).obs:
            be.core.core.add_observation(dataclasses.replace(o, object_id=oid))
    be.last_seen_s = {"box_a": 20.0, "duck": 5.0}
    reasons = {e.object_id: e.status_reason for e in be.republished(16.0)}
    assert reasons["duck"] == "lost: no observation for 11.0 s" and not reasons["box_a"].startswith("lost")
    be.republished(17.0)
    assert node.counters["objects_lost"] == 1  # once per loss
    be.core.moving["duck"] = True  # carried: not lost
    assert not {e.object_id: e.status_reason for e in be.republished(30.0)}["duck"].startswith("lost")
    be.core.moving["duck"] = False
    be.last_seen_s["duck"] = 29.0  # seen again
    assert not any(e.status_reason.startswith("lost") for e in be.republished(30.0))
    assert not any(e.status_reason.startswith("lost") for e in be.republished(None))  # no clock yet
    never = _Backend(BackendConfig(lost_after_s=0.0), _Node(), be.core)
    assert not any(e.status_reason.startswith("lost") for e in never.republished(1e6))
    with pytest.raises(ValueError, match="lost_after_s"):
        BackendConfig(lost_after_s=-1.0)
