"""The driver's command state machine (robot_sim.driver) against a fake world: every
transition of the driver contract, the order of statuses and their reason texts."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_sim.driver import CommandDriver, InvalidCommand, command_kind
from tests.support.driver_world import FakeConfig, FakeWorld, Rig, gripper, stop, trajectory


@pytest.fixture
def rig() -> Rig:
    return Rig()


# ------------------------------------------------------------------ trajectories
def test_trajectory_accepted_then_succeeded(rig: Rig) -> None:
    seq = rig.send(trajectory(duration_s=1.0))
    rig.run_until(1.5)
    assert rig.of("trajectory", seq) == [
        ("accepted", "2 points, 1.00 s"),
        ("succeeded", "succeeded, final error 0.0000 rad"),
    ]
    assert [s.stamp_s for s in rig.statuses] == pytest.approx([0.0, 1.0])
    assert rig.driver.active_trajectory_seq is None


def test_trajectory_the_world_aborts_is_aborted(rig: Rig) -> None:
    rig.world.outcome = "aborted"
    seq = rig.send(trajectory())
    rig.run_until(1.5)
    assert rig.of("trajectory", seq)[-1] == ("aborted", "aborted, final error 0.0000 rad")


def test_invalid_trajectory_is_rejected_with_the_world_reason_and_counted(rig: Rig) -> None:
    seq = rig.send(trajectory(bad=True))
    rig.tick()
    assert rig.of("trajectory", seq) == [("rejected", "trajectory positions are not finite")]
    assert rig.counts == ["trajectories_rejected"]
    assert not [c for c in rig.world.calls if c[0] == "start"]


@pytest.mark.parametrize("kind", ["trajectory", "gripper", "stop"])
def test_malformed_message_is_rejected_with_its_reason(rig: Rig, kind: str) -> None:
    seq = rig.send(InvalidCommand(kind, "CDR too short"))
    rig.tick()
    assert rig.of(kind, seq) == [("rejected", "malformed message: CDR too short")]
    assert rig.world.calls == [] and rig.counts == []


def test_stale_commands_are_rejected_stamp_zero_is_now(rig: Rig) -> None:
    rig.run_until(2.0)
    t_old = rig.send(trajectory(stamp_s=1.49))
    g_old = rig.send(gripper(stamp_s=1.49))
    t_fresh = rig.send(trajectory(stamp_s=1.51))
    rig.tick()
    stale = "stale: stamped 0.510 s ago (max_command_age_s 0.5)"
    assert rig.of("trajectory", t_old) == [("rejected", stale)]
    assert rig.of("gripper", g_old) == [("rejected", stale)]
    assert rig.states("trajectory", t_fresh) == ["accepted"]
    rig.run_until(10.0)
    now = rig.send(trajectory(stamp_s=0.0))  # long after t = 0: still "now"
    g_now = rig.send(gripper(stamp_s=0.0))
    rig.tick()
    assert rig.states("trajectory", now) == ["accepted"]
    assert rig.states("gripper", g_now) == ["accepted"]


def test_future_trajectory_is_scheduled_and_started_at_its_stamp(rig: Rig) -> None:
    seq = rig.send(trajectory(stamp_s=1.0, duration_s=0.5))
    rig.tick()
    assert rig.of("trajectory", seq) == [("accepted", "scheduled to start at 1.000 s")]
    assert rig.driver.scheduled == ((1.0, seq),)
    rig.run_until(1.0)
    assert not [c for c in rig.world.calls if c[0] == "start"]  # held until its stamp
    rig.run_until(2.0)
    assert [c for c in rig.world.calls if c[0] == "start"] == [("start", 1, pytest.approx(1.0))]
    assert rig.of("trajectory", seq)[1:] == [("succeeded", "succeeded, final error 0.0000 rad")]
    assert rig.statuses[-1].stamp_s == pytest.approx(1.5)


def test_stamp_within_half_a_physics_step_starts_now(rig: Rig) -> None:
    seq = rig.send(trajectory(stamp_s=0.004))  # physics at 100 Hz: half a step is 5 ms
    rig.tick()
    assert rig.of("trajectory", seq) == [("accepted", "2 points, 1.00 s")]
    assert rig.driver.scheduled == ()


def test_scheduled_trajectory_is_checked_when_it_arrives(rig: Rig) -> None:
    seq = rig.send(trajectory(stamp_s=1.0, bad=True))
    rig.tick()
    assert rig.of("trajectory", seq) == [("rejected", "trajectory positions are not finite")]
    assert rig.counts == ["trajectories_rejected"] and rig.driver.scheduled == ()


def test_scheduled_trajectory_that_cannot_start_at_its_stamp_is_aborted(rig: Rig) -> None:
    seq = rig.send(trajectory(stamp_s=1.0))
    rig.tick()
    rig.world.start_error = "start point 0.300 rad from the current state"
    rig.run_until(1.5)
    assert rig.of("trajectory", seq) == [
        ("accepted", "scheduled to start at 1.000 s"),
        ("aborted", "could not start at its stamp: start point 0.300 rad from the current state"),
    ]
    assert rig.counts == []  # an accepted command is aborted, not counted as rejected


def test_scheduled_trajectories_start_earliest_first_and_replace(rig: Rig) -> None:
    late = rig.send(trajectory(stamp_s=2.0, duration_s=1.0))
    early = rig.send(trajectory(stamp_s=1.0, duration_s=1.5))
    rig.tick()
    assert rig.driver.scheduled == ((1.0, early), (2.0, late))
    rig.run_until(4.0)
    assert rig.of("trajectory", early)[1:] == [("aborted", f"replaced by #{late}")]
    assert rig.states("trajectory", late) == ["accepted", "succeeded"]
    assert [c[2] for c in rig.world.calls if c[0] == "start"] == pytest.approx([1.0, 2.0])


def test_newer_trajectory_replaces_the_active_one(rig: Rig) -> None:
    a = rig.send(trajectory(duration_s=2.0))
    rig.tick(10)
    b = rig.send(trajectory(duration_s=0.5))
    rig.tick()
    assert [(s.command_seq, s.state, s.reason) for s in rig.statuses] == [
        (a, "accepted", "2 points, 2.00 s"),
        (a, "aborted", f"replaced by #{b}"),  # the old one first, then the new one's answer
        (b, "accepted", "2 points, 0.50 s"),
    ]
    rig.run_until(3.0)
    assert rig.states("trajectory", a) == ["accepted", "aborted"]  # never a second terminal
    assert rig.states("trajectory", b) == ["accepted", "succeeded"]


def test_rejected_trajectory_leaves_the_active_one_running(rig: Rig) -> None:
    a = rig.send(trajectory(duration_s=1.0))
    rig.tick()
    rig.send(trajectory(bad=True))
    rig.run_until(1.5)
    assert rig.states("trajectory", a) == ["accepted", "succeeded"]


# ------------------------------------------------------------------ stop
def test_stop_cancels_scheduled_and_active_and_holds(rig: Rig) -> None:
    sched = rig.send(trajectory(stamp_s=5.0))
    active = rig.send(trajectory(duration_s=2.0))
    grip = rig.send(gripper(0.02))
    rig.tick(10)
    n = len(rig.statuses)
    halt = rig.send(stop())
    rig.tick()
    assert [(s.command, s.command_seq, s.state, s.reason) for s in rig.statuses[n:]] == [
        ("trajectory", sched, "aborted", "canceled by a stop command"),
        ("trajectory", active, "aborted", "stopped by a stop command"),
        ("stop", halt, "succeeded", "holding position"),
    ]
    assert ("stop", pytest.approx(0.1)) in rig.world.calls
    assert rig.driver.active_gripper_seq == grip  # the gripper is not a stop's business
    rig.run_until(6.0)
    assert not [c for c in rig.world.calls if c[0] == "start" and c[2] > 0.0]  # sched never starts
    assert rig.states("trajectory", active) == ["accepted", "aborted"]
    assert rig.states("gripper", grip) == ["accepted", "succeeded"]


def test_stop_when_idle_only_succeeds(rig: Rig) -> None:
    seq = rig.send(stop())
    rig.tick()
    assert rig.of("stop", seq) == [("succeeded", "holding position")]
    assert [c[0] for c in rig.world.calls] == ["stop"]


def test_queued_commands_are_handled_before_due_scheduled_ones(rig: Rig) -> None:
    sched = rig.send(trajectory(stamp_s=0.5))
    rig.run_until(0.5)
    halt = rig.send(stop())  # arrives in the step where sched is due: the stop comes first
    rig.tick()
    assert rig.of("trajectory", sched)[-1] == ("aborted", "canceled by a stop command")
    assert rig.states("stop", halt) == ["succeeded"]
    assert not [c for c in rig.world.calls if c[0] == "start"]


# ------------------------------------------------------------------ gripper
def test_gripper_reaches_its_width(rig: Rig) -> None:
    seq = rig.send(gripper(0.02, 30.0))
    rig.run_until(2.0)
    assert rig.of("gripper", seq) == [
        ("accepted", "width 0.020 m, force 30 N"),
        ("succeeded", "reached at width 0.0200 m, force 0.0 N"),
    ]
    assert rig.statuses[-1].stamp_s == pytest.approx(0.61)  # 0.06 m at 0.1 m/s, then one still step


def test_gripper_is_not_judged_before_50_ms(rig: Rig) -> None:
    seq = rig.send(gripper(0.08))  # already there: not moving from the start
    rig.run_until(1.0)
    assert rig.states("gripper", seq) == ["accepted", "succeeded"]
    assert rig.statuses[-1].stamp_s == pytest.approx(0.06)


def test_gripper_stalled_on_an_object_succeeds(rig: Rig) -> None:
    rig.world.block_width_m = 0.03
    seq = rig.send(gripper(0.0, 40.0))
    rig.run_until(2.0)
    assert rig.of("gripper", seq)[1:] == [("succeeded", "stalled (blocked) at width 0.0300 m, force 20.0 N")]


def test_gripper_that_does_not_settle_is_aborted_at_its_timeout(rig: Rig) -> None:
    rig.world.stuck_moving = True
    seq = rig.send(gripper(0.02))
    rig.run_until(3.0)
    assert rig.of("gripper", seq)[1:] == [("aborted", "did not settle in 1.0 s")]
    assert rig.statuses[-1].stamp_s == pytest.approx(1.01)
    assert rig.driver.active_gripper_seq is None


def test_newer_gripper_command_replaces_the_active_one(rig: Rig) -> None:
    g1 = rig.send(gripper(0.02))
    rig.tick(5)
    rig.send(gripper(0.5))  # rejected: does not replace anything
    g2 = rig.send(gripper(0.04, 20.0))
    rig.tick()
    assert [(s.command_seq, s.state, s.reason) for s in rig.statuses] == [
        (g1, "accepted", "width 0.020 m, force 30 N"),
        (g2 - 1, "rejected", "gripper width 0.5 m outside [0, 0.08]"),
        (g1, "aborted", f"replaced by #{g2}"),
        (g2, "accepted", "width 0.040 m, force 20 N"),
    ]
    rig.run_until(2.0)
    assert rig.states("gripper", g1) == ["accepted", "aborted"]
    assert rig.states("gripper", g2) == ["accepted", "succeeded"]


def test_gripper_force_out_of_range_is_rejected_not_counted(rig: Rig) -> None:
    seq = rig.send(gripper(0.02, 0.0))
    rig.tick()
    assert rig.of("gripper", seq) == [("rejected", "gripper force 0.0 N outside (0, 70.0]")]
    assert rig.counts == [] and rig.world.calls == []


# ------------------------------------------------------------------ queue and input
def test_full_queue_drops_counts_and_never_answers() -> None:
    rig = Rig(max_pending=2)
    assert rig.driver.submit(stop(), 1) and rig.driver.submit(gripper(), 2)
    assert not rig.driver.submit(trajectory(), 3)
    assert rig.counts == ["commands_dropped"]
    rig.tick()
    assert [(s.command, s.command_seq) for s in rig.statuses] == [("stop", 1), ("gripper", 2)]
    assert rig.of("trajectory", 3) == []
    assert rig.driver.submit(trajectory(), 4)  # room again once the stepping thread drained it


def test_bad_driver_input_raises() -> None:
    with pytest.raises(ValueError, match="max_pending must be >= 1"):
        CommandDriver(FakeWorld(), FakeConfig(), lambda s: None, max_pending=0)
    driver = CommandDriver(FakeWorld(), FakeConfig(), lambda s: None)
    with pytest.raises(ValueError, match="not a driver command: str"):
        driver.submit("stop", 1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="not a driver command: int"):
        driver.handle(3, 1)  # type: ignore[arg-type]
    assert command_kind(InvalidCommand("gripper", "x")) == "gripper"


# ------------------------------------------------------------------ property: one answer, one end
_TRAJ = st.tuples(
    st.just("trajectory"),
    st.sampled_from(["now", "future", "stale", "bad", "bad_future"]),
    st.sampled_from([0.05, 0.3, 1.0]),
)
_GRIP = st.tuples(
    st.just("gripper"), st.sampled_from(["open", "close", "blocked", "stuck", "range", "stale"])
)
_ACTION = st.one_of(
    _TRAJ,
    _GRIP,
    st.tuples(st.just("stop")),
    st.tuples(st.just("invalid"), st.sampled_from(["trajectory", "gripper", "stop"])),
    st.tuples(st.just("step"), st.integers(1, 60)),
    st.tuples(st.just("start_error"), st.booleans()),
    st.tuples(st.just("outcome"), st.sampled_from(["succeeded", "aborted"])),
)


def _apply(rig: Rig, action: tuple) -> tuple[str, int] | None:
    """Carry out one action; the (kind, seq) of the command it sent, if any."""
    w, now = rig.world, rig.world.time_s
    kind = action[0]
    if kind == "step":
        rig.tick(action[1])
        return None
    if kind == "start_error":
        w.start_error = "start point too far" if action[1] else ""
        return None
    if kind == "outcome":
        w.outcome = action[1]
        return None
    if kind == "stop":
        return "stop", rig.send(stop())
    if kind == "invalid":
        return action[1], rig.send(InvalidCommand(action[1], "garbage"))
    variant = action[1]
    stamp = {"stale": now - 1.0, "future": now + 0.5, "bad_future": now + 0.5}.get(variant, now)
    if kind == "trajectory":
        cmd = trajectory(stamp_s=stamp, duration_s=action[2], bad=variant.startswith("bad"))
        return "trajectory", rig.send(cmd)
    w.block_width_m = 0.03 if variant == "blocked" else None
    w.stuck_moving = variant == "stuck"
    width = {"open": 0.08, "range": 0.5}.get(variant, 0.0)
    return "gripper", rig.send(gripper(width, stamp_s=stamp))


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.lists(_ACTION, max_size=40))
def test_every_command_gets_one_answer_then_at_most_one_end_in_order(actions: list[tuple]) -> None:
    rig = Rig()
    rig.run_until(1.5)  # old enough for a stale stamp
    sent = [s for s in (_apply(rig, a) for a in actions) if s is not None]
    rig.world.start_error = ""
    rig.run_until(rig.world.time_s + 5.0)  # every trajectory and gripper command ends by then
    stamps = [s.stamp_s for s in rig.statuses]
    assert stamps == sorted(stamps)
    assert {(s.command, s.command_seq) for s in rig.statuses} == set(sent)
    for kind, seq in sent:
        states = rig.states(kind, seq)
        if kind == "stop" and states != ["rejected"]:
            assert states == ["succeeded"]  # a stop is never refused; answered at once
        elif states[0] == "rejected":
            assert states == ["rejected"]
        else:
            assert states[0] == "accepted" and len(states) == 2, states
            assert states[1] in ("succeeded", "aborted")
    assert rig.driver.active_trajectory_seq is None and rig.driver.active_gripper_seq is None
    assert rig.driver.scheduled == ()
