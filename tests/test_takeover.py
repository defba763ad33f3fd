"""Who is in charge, on plain values: the control watch and the session after a takeover
(issue "The pilot stays in charge", item 1). No sockets, no event loop, every time given."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swingdamp.link.px4 import M, Mode, Setpoint
from swingdamp.link.session import TakenOver
from swingdamp.link.takeover import ControlWatch, Takeover
from tests.test_session import ack, connected, heartbeat, position, px4, sent

NOT_COMMANDS = ("HEARTBEAT", "TIMESYNC")


def current_mode(mode: Mode):
    return px4(M.MAVLink_current_mode_message(0, mode.custom_mode, mode.custom_mode))


def fed(s, t, msg=None):
    """``msg`` at ``t`` after a position at ``t`` (the watchdog hears the vehicle all along)."""
    s.on_message(position(t), t)
    if msg is not None:
        s.on_message(msg, t)
    return s


def flying_offboard():
    """A session that armed, took off and entered OFFBOARD as the stages do, streaming a setpoint."""
    s = connected()
    arm = s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, now=0.0, what="arm")
    s.on_message(ack(M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED), 0.05)
    s.on_message(heartbeat(Mode.HOLD, armed=True), 0.1)
    assert arm.done
    s.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.5, now=0.2, what="takeoff")
    s.on_message(ack(M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_ACCEPTED), 0.25)
    s.on_message(heartbeat(Mode.TAKEOFF, armed=True), 0.3)
    s.on_message(heartbeat(Mode.HOLD, armed=True), 5.0)
    s.on_message(position(5.0), 5.0)
    s.start_stream(Setpoint.velocity_ne(0.0, 0.0, -2.5, 0.0))
    op = s.set_mode(Mode.OFFBOARD, 6.0)
    fed(s, 6.05, ack(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED))
    fed(s, 6.06, current_mode(Mode.OFFBOARD))
    assert op.done and op.result() == Mode.OFFBOARD
    sent(fed(s, 6.1), 6.1)
    assert s.takeover is None
    return s


def test_the_modes_the_companion_asked_for_are_not_a_takeover():
    s = flying_offboard()
    s.set_mode(Mode.HOLD, 10.0)
    fed(s, 10.1, heartbeat(Mode.HOLD, armed=True))
    s.command(M.MAV_CMD_NAV_LAND, now=11.0, what="land")
    fed(s, 11.1, heartbeat(Mode.LAND, armed=True))
    s.on_message(heartbeat(Mode.LAND, armed=False), 20.0)  # PX4 disarms after landing: asked for
    fed(s, 20.1, heartbeat(Mode.HOLD, armed=False))
    assert s.takeover is None


def test_changes_before_the_companion_commands_anything_are_not_a_takeover():
    s = connected()
    fed(s, 1.0, heartbeat(Mode.POSCTL))
    fed(s, 2.0, heartbeat(Mode.HOLD, armed=True))
    assert s.takeover is None


@pytest.mark.parametrize("mode", [Mode.POSCTL, Mode.HOLD, Mode.RTL, Mode.LAND])
def test_leaving_offboard_unasked_is_a_takeover_and_nothing_more_is_sent(mode):
    s = flying_offboard()
    s.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 10000, now=6.2, what="a retried command in flight")
    fed(s, 7.0, current_mode(mode))
    assert s.takeover is not None and s.takeover.mode == mode.name and s.takeover.was == "OFFBOARD"
    for t in (7.0, 7.03, 7.5, 8.0, 9.0, 12.0):  # retries, keep-alive, timers: none of it goes out
        s.on_message(position(t), t)
        assert {m.get_type() for m in sent(s, t)} <= set(NOT_COMMANDS)
        assert {m.get_type() for m in s.output(t)} <= set(NOT_COMMANDS)
    with pytest.raises(TakenOver, match=f"taken over .PX4 now in {mode.name}, by "):
        s.send_setpoint(Setpoint.velocity_ne(1.0, 0.0, -2.5, 0.0))
    for start in (lambda: s.set_mode(Mode.OFFBOARD, 13.0), lambda: s.command(M.MAV_CMD_NAV_LAND, now=13.0),
                  lambda: s.get_param("MPC_XY_VEL_P_ACC", 13.0)):
        with pytest.raises(TakenOver):
            start()
    assert sent(fed(s, 13.0), 13.0, "COMMAND_LONG") == [] and sent(s, 13.0, "PARAM_SET") == []


def test_operations_in_flight_fail_with_the_takeover():
    s = flying_offboard()
    op = s.set_mode(Mode.HOLD, 8.0)
    fed(s, 8.01, heartbeat(Mode.POSCTL, armed=True))
    assert op.done
    with pytest.raises(TakenOver):
        op.result()


def test_a_disarm_nobody_of_ours_asked_for_is_a_takeover():
    s = flying_offboard()
    fed(s, 7.0, heartbeat(Mode.OFFBOARD, armed=False))
    assert s.takeover is not None and s.takeover.disarmed
    with pytest.raises(TakenOver, match="PX4 disarmed the vehicle"):
        s.check()
    assert {m.get_type() for m in sent(fed(s, 7.5), 7.5)} <= set(NOT_COMMANDS)


def test_a_takeover_during_the_takeoff_counts():
    s = connected()
    s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, now=0.0)
    fed(s, 0.1, heartbeat(Mode.HOLD, armed=True))
    s.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.5, now=0.2)
    fed(s, 0.3, heartbeat(Mode.TAKEOFF, armed=True))
    fed(s, 1.0, heartbeat(Mode.POSCTL, armed=True))
    assert s.takeover is not None and s.takeover.was == "TAKEOFF"


def test_who_did_it_comes_from_the_statustexts_around_it():
    s = flying_offboard()
    fed(s, 7.0, current_mode(Mode.RTL))
    fed(s, 7.1, px4(M.MAVLink_statustext_message(3, b"Failsafe activated: Low battery level! Return")))
    with pytest.raises(TakenOver, match="by PX4's failsafe: 'Failsafe activated: Low battery"):
        s.check()
    tk = Takeover(at=1.0, t_s=1.0, mode="POSCTL", was="OFFBOARD", disarmed=False)
    assert tk.describe([(20.0, 3, "Failsafe activated")]) == \
        "taken over (PX4 now in POSCTL, by the pilot (RC mode switch))"
    assert "a ground station or the pilot" in Takeover(1.0, 1.0, "HOLD", "OFFBOARD", False).describe()


def test_after_the_link_was_lost_a_failsafe_is_not_a_second_verdict():
    s = flying_offboard()
    s.declare_lost("no LOCAL_POSITION_NED for 0.6 s")
    fed(s, 9.0, heartbeat(Mode.RTL, armed=True))
    assert s.takeover is None


def test_a_late_report_of_the_previous_request_is_not_a_takeover():
    w = ControlWatch()
    w.observe("HOLD", False, 0.0, 0.0)
    w.asked(arm=True)
    w.asked(("TAKEOFF", "HOLD"))
    w.observe("TAKEOFF", True, 1.0, 1.0)
    w.asked(("OFFBOARD",))
    assert w.observe("HOLD", True, 2.0, 2.0) is None  # the takeoff's end, reported after we asked for OFFBOARD
    assert w.observe("OFFBOARD", True, 3.0, 3.0) is None
    assert w.observe("HOLD", True, 4.0, 4.0) is not None  # now that OFFBOARD took effect, Hold is not ours


MODES = [m.name for m in Mode]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(MODES), st.booleans()), min_size=1, max_size=30))
def test_the_watch_reports_the_first_unasked_change_once(reports):
    w = ControlWatch()
    w.observe("HOLD", False, 0.0, 0.0)
    w.asked(("OFFBOARD",), arm=True)
    expected, mode0, armed0 = None, "HOLD", False  # a plain model: only OFFBOARD was asked for
    for i, (mode, armed) in enumerate(reports, start=1):
        if expected is None and ((mode != mode0 and mode != "OFFBOARD") or (armed0 and not armed)):
            expected = i
        mode0, armed0 = mode, armed
    seen = [i for i, (mode, armed) in enumerate(reports, start=1) if w.observe(mode, armed, float(i), float(i))]
    assert seen == ([] if expected is None else [expected])
    assert (w.takeover is None) == (expected is None)
