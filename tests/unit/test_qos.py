"""Zenoh QoS per topic: the control loop ahead of bulk data."""

from __future__ import annotations

import pytest


def test_control_topics_go_ahead_of_bulk_data():
    from messages.keys import PRIORITIES, TOPICS, qos_of

    assert qos_of("robot/stop") == ("real_time", True)
    for name in ("clock", "robot/joint_states", "robot/joint_trajectory", "robot/command_status"):
        assert qos_of(name) == ("interactive_high", True)
    assert qos_of("camera/wrist/depth") == qos_of("camera/{camera}/depth") == ("data_low", False)
    assert qos_of("estimator/estimates") == ("data", False)
    assert all(qos_of(t.name)[0] in PRIORITIES for t in TOPICS)
    with pytest.raises(ValueError):
        qos_of("robot/unknown")
