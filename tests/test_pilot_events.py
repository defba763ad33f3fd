"""Scenario events: the safety pilot, a ground station and PX4's own failsafes take the vehicle
as PX4's commander does (mode, STATUSTEXT, SYS_STATUS), at a time or a condition, and the
plant's protocol counts what the companion still sent after the takeover."""

import math

import pytest

from swingdamp.sim.autopilot import NavState, PositionTarget
from swingdamp.sim.params import PX4_MODE_NAMES, EventKind, Scenario
from swingdamp.sim.plant import Plant
from swingdamp.sim.px4_protocol import M, Px4Protocol
from swingdamp.sim.scenario import ScenarioError, load_scenario, scenario_from_mapping
from swingdamp.sim.scripted import SETPOINT_PERIOD_S, enter_offboard, take_off
from tests.test_px4_protocol import decode
from tests.test_scenario import ROOT

NAN = math.nan
TICK_S = 0.02  # the commander's period: events fire within one
GCS = M.MAVLink(None, srcSystem=255, srcComponent=190)


def scenario(events, has_rc=True, px4=None):
    return scenario_from_mapping({"has_rc": has_rc, "payload": {"kind": "none"}, "noise": {"enabled": False},
                                  "px4": px4 or {}, "events": events})


def fly_offboard(events, has_rc=True, px4=None, protocol=False):
    """Take off, hover, stream a 1 m/s north velocity setpoint and enter OFFBOARD; returns
    (plant, setpoint, t of the OFFBOARD entry, protocol or None)."""
    plant = Plant(scenario(events, has_rc, px4))
    proto = Px4Protocol(plant) if protocol else None
    z = take_off(plant, 2.5, hover_s=0.5)
    target = PositionTarget(pos=(NAN, NAN, z), vel=(1.0, 0.0, NAN))
    enter_offboard(plant, target)
    t_entry, mode = plant.autopilot.mode_changes[-1]
    assert mode == NavState.OFFBOARD
    return plant, target, t_entry, proto


def stream(plant, target, seconds):
    """The companion keeps streaming its setpoint at 50 Hz, whatever the mode."""
    for _ in range(int(round(seconds / SETPOINT_PERIOD_S))):
        plant.autopilot.set_position_target(target)
        plant.advance(SETPOINT_PERIOD_S)


def texts_since(ap, t0):
    return [(sev, text) for t, sev, text in ap.events if t >= t0 - 1e-9]


def changes_since(ap, t0):
    return [(t, mode) for t, mode in ap.mode_changes if t >= t0 - 1e-9]


def near(t, expected):
    """``t`` is the first commander tick at or after ``expected``."""
    return -1e-9 <= t - expected <= TICK_S + 1e-9


def test_event_mode_names_are_px4_nav_states():
    assert set(PX4_MODE_NAMES) == {s.name for s in NavState}


# ---------------------------------------------------------------------- the pilot and a GCS
def test_rc_mode_switch_takes_the_vehicle_at_once_without_statustext():
    plant, target, t_entry, _ = fly_offboard([{"kind": "rc_mode_switch", "after_mode": "OFFBOARD", "after_s": 1.5}])
    ap = plant.autopilot
    stream(plant, target, 2.0)
    (t_sw, mode), = changes_since(ap, t_entry + 0.01)
    assert mode == NavState.POSCTL and near(t_sw, t_entry + 1.5)  # the default switch position
    assert texts_since(ap, t_sw) == []  # PX4 sends no STATUSTEXT for an RC mode switch
    tk = ap.takeover
    assert tk.t_s == ap.takeover_at_s == t_sw and tk.kind == EventKind.RC_MODE_SWITCH
    assert tk.mode == NavState.POSCTL and tk.armed


def test_offboard_setpoints_after_an_rc_switch_do_not_bring_offboard_back():
    plant, target, t_entry, proto = fly_offboard(
        [{"kind": "rc_mode_switch", "after_mode": "OFFBOARD", "after_s": 1.0}], protocol=True)
    ap = plant.autopilot
    z = target.pos[2]
    sp = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 2531, 0, 0, z,
                                                         1.0, 0.0, 0, 0, 0, 0, 0, 0).pack(GCS)
    n_after = 0
    for _ in range(250):  # 5 s of setpoints over the link, through and after the switch
        n_after += ap.takeover is not None
        proto.receive_datagram(sp)
        plant.advance(SETPOINT_PERIOD_S)
        proto.poll()
    assert ap.nav_state == NavState.POSCTL and [m for _, m in changes_since(ap, t_entry + 0.01)] == [NavState.POSCTL]
    assert math.hypot(*plant.truth().velocity_mps[:2]) < 0.3  # Position holds; the 1 m/s setpoint is ignored
    assert 190 <= n_after <= 210 and proto.after_takeover == {"SET_POSITION_TARGET_LOCAL_NED": n_after}
    # a DO_SET_MODE OFFBOARD would be accepted, as PX4 accepts it: the companion must not send one
    frames = proto.receive_datagram(M.MAVLink_command_long_message(
        1, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0, 0, 0, 0, 0).pack(GCS))
    assert [m.result for m in decode(frames)] == [M.MAV_RESULT_ACCEPTED] and ap.nav_state == NavState.OFFBOARD


def test_gcs_mode_holds_through_the_commander():
    plant, target, t_entry, _ = fly_offboard([{"kind": "gcs_mode", "after_mode": "OFFBOARD", "after_s": 0.5}],
                                             has_rc=False)
    ap = plant.autopilot
    stream(plant, target, 1.5)
    (t_sw, mode), = changes_since(ap, t_entry + 0.01)
    assert mode == NavState.AUTO_LOITER and near(t_sw, t_entry + 0.5)  # the default: Hold
    assert texts_since(ap, t_sw) == []
    assert ap.takeover.kind == EventKind.GCS_MODE and ap.takeover.mode == NavState.AUTO_LOITER


def test_a_refused_gcs_mode_is_no_takeover():
    plant = Plant(scenario([{"kind": "gcs_mode", "mode": "OFFBOARD", "after_mode": "AUTO_LOITER", "after_s": 0.5}]))
    ap = plant.autopilot
    take_off(plant, 2.5, hover_s=1.0)  # armed in Hold without a setpoint stream
    assert len(ap.fired_events) == 1 and ap.nav_state == NavState.AUTO_LOITER and ap.takeover is None
    assert (4, "Switching to Offboard is currently not possible: no offboard signal") in texts_since(ap, 0.0)


def test_disarm_event_is_a_forced_disarm():
    plant, target, t_entry, _ = fly_offboard([{"kind": "disarm", "after_mode": "OFFBOARD", "after_s": 0.5}])
    ap = plant.autopilot
    stream(plant, target, 1.0)
    assert not ap.armed and (6, "Disarmed by external command") in texts_since(ap, t_entry)
    tk = ap.takeover
    assert tk.kind == EventKind.DISARM and not tk.armed and tk.mode == NavState.OFFBOARD
    assert near(tk.t_s, t_entry + 0.5)


# ---------------------------------------------------------------------- PX4's failsafes
def test_rc_loss_in_offboard_holds_then_returns_by_default():
    """NAV_RCL_ACT 2 (Return), COM_RCL_EXCEPT 0 (Offboard not exempt): COM_RC_LOSS_T after the
    RC goes silent, Hold for COM_FAIL_ACT_T (5 s), then Return."""
    plant, target, t_entry, _ = fly_offboard([{"kind": "rc_loss", "after_mode": "OFFBOARD", "after_s": 1.0}])
    ap = plant.autopilot
    stream(plant, target, 7.0)
    (t_hold, m1), (t_rtl, m2) = changes_since(ap, t_entry + 0.01)
    assert m1 == NavState.AUTO_LOITER and near(t_hold, t_entry + 1.0 + 0.5)
    assert m2 == NavState.AUTO_RTL and abs(t_rtl - t_hold - 5.0) < 1e-6
    assert texts_since(ap, t_hold) == [(2, "Failsafe activated: entering Hold for 5 seconds"),
                                       (2, "Failsafe activated")]
    assert ap.rc_lost and ap.takeover.kind == EventKind.RC_LOSS and ap.takeover.t_s == t_hold


def test_rc_loss_with_offboard_exempt_keeps_offboard_and_offboard_loss_then_returns():
    plant, target, t_entry, _ = fly_offboard([{"kind": "rc_loss", "after_mode": "OFFBOARD", "after_s": 0.5}],
                                             px4={"COM_RCL_EXCEPT": 4})
    ap = plant.autopilot
    stream(plant, target, 2.0)
    assert ap.rc_lost and ap.nav_state == NavState.OFFBOARD and ap.takeover is None
    plant.advance(1.5)  # the companion stops: offboard loss without RC falls through to NAV_RCL_ACT
    assert ap.nav_state == NavState.AUTO_RTL and ap.takeover is None  # the companion's own failure


def test_with_rc_offboard_loss_goes_to_position():
    plant, target, t_entry, _ = fly_offboard([])
    ap = plant.autopilot
    stream(plant, target, 1.0)
    plant.advance(1.5)
    assert [m for _, m in changes_since(ap, t_entry + 0.01)] == [NavState.POSCTL]  # COM_OBL_RC_ACT 0


def test_rc_switch_during_the_failsafe_hold_is_a_takeover_of_the_failsafe():
    plant, target, t_entry, _ = fly_offboard([{"kind": "geofence_breach", "after_mode": "OFFBOARD", "after_s": 0.5},
                                              {"kind": "rc_mode_switch", "after_mode": "OFFBOARD", "after_s": 2.5}],
                                             px4={"GF_ACTION": 3})
    ap = plant.autopilot
    stream(plant, target, 8.0)
    assert [m for _, m in changes_since(ap, t_entry + 0.01)] == [NavState.AUTO_LOITER, NavState.POSCTL]
    assert ap.takeover.kind == EventKind.GEOFENCE_BREACH  # the first one; no Return after the Hold


@pytest.mark.parametrize("level,text,severity,pct", [("low", "Low battery", 2, 14),
                                                     ("critical", "Critical battery", 2, 6),
                                                     ("emergency", "Emergency battery level", 0, 4)])
def test_battery_warnings_only_warn_by_default(level, text, severity, pct):
    """COM_LOW_BAT_ACT 0: the battery check's STATUSTEXT, SYS_STATUS below the threshold, no mode change."""
    plant, target, t_entry, proto = fly_offboard(
        [{"kind": "battery_low", "level": level, "after_mode": "OFFBOARD", "after_s": 0.5}], protocol=True)
    ap = plant.autopilot
    proto.poll()
    stream(plant, target, 1.0)
    msgs = decode(proto.poll())
    assert ap.nav_state == NavState.OFFBOARD and ap.takeover is None
    assert texts_since(ap, t_entry + 0.01) == [(severity, text)]
    st = [m for m in msgs if m.get_type() == "STATUSTEXT"]
    assert [(m.severity, m.text) for m in st] == [(severity, text)]
    plant.advance(0.3)
    sys = [m for m in decode(proto.poll()) if m.get_type() == "SYS_STATUS"]
    assert sys and sys[-1].battery_remaining == pct
    assert not sys[-1].onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_BATTERY


def test_sys_status_battery_before_any_event():
    plant = Plant(scenario([], has_rc=False))
    proto = Px4Protocol(plant)
    plant.advance(0.5)
    sys = [m for m in decode(proto.poll()) if m.get_type() == "SYS_STATUS"][-1]
    assert sys.battery_remaining == 90 and sys.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_BATTERY
    assert not sys.onboard_control_sensors_present & M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER  # no RC


def test_critical_battery_on_the_ground_denies_arming():
    plant = Plant(scenario([{"kind": "battery_low", "level": "critical", "at_s": 0.5}], has_rc=False))
    proto = Px4Protocol(plant)
    plant.advance_to(2.5)
    ap = plant.autopilot
    res = ap.arm()
    assert not res.ok and res.text == "Arming denied: Resolve system health failures first"
    sys = [m for m in decode(proto.poll()) if m.get_type() == "SYS_STATUS"][-1]
    assert not sys.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert ap.takeover is None  # disarmed: nothing to take


@pytest.mark.parametrize("act,expected", [(3, [NavState.AUTO_LOITER, NavState.AUTO_RTL, NavState.AUTO_LAND]),
                                          (2, [NavState.AUTO_LOITER, NavState.AUTO_LAND])])
def test_battery_failsafe_returns_or_lands_when_configured(act, expected):
    """COM_LOW_BAT_ACT 3: critical -> Hold 5 s, Return; emergency -> Land at once (already in a
    failsafe). 2: critical -> Hold 5 s, Land; emergency: already landing."""
    plant, target, t_entry, _ = fly_offboard(
        [{"kind": "battery_low", "level": "critical", "after_mode": "OFFBOARD", "after_s": 0.5},
         {"kind": "battery_low", "level": "emergency", "after_mode": "OFFBOARD", "after_s": 7.0}],
        px4={"COM_LOW_BAT_ACT": act})
    ap = plant.autopilot
    stream(plant, target, 8.0)
    changes = changes_since(ap, t_entry + 0.01)
    assert [m for _, m in changes] == expected
    assert near(changes[0][0], t_entry + 0.5) and abs(changes[1][0] - changes[0][0] - 5.0) < 1e-6
    texts = [text for _, text in texts_since(ap, t_entry + 0.01)]
    assert texts[:3] == ["Critical battery", "Failsafe activated: entering Hold for 5 seconds", "Failsafe activated"]
    assert texts[3] == "Emergency battery level"
    if act == 3:
        assert near(changes[2][0], t_entry + 7.0) and texts[4:] == ["Failsafe activated"]
    else:
        assert texts.count("Failsafe activated") == 1  # already landing: nothing new to notify
    assert ap.takeover.kind == EventKind.BATTERY_LOW and ap.takeover.mode == NavState.AUTO_LOITER


def test_geofence_breach_holds_by_default():
    plant, target, t_entry, proto = fly_offboard(
        [{"kind": "geofence_breach", "after_mode": "OFFBOARD", "after_s": 0.5}], has_rc=False, protocol=True)
    ap = plant.autopilot
    proto.poll()
    stream(plant, target, 1.0)
    msgs = decode(proto.poll())
    (t_hold, mode), = changes_since(ap, t_entry + 0.01)
    assert mode == NavState.AUTO_LOITER and near(t_hold, t_entry + 0.5)  # GF_ACTION 2: Hold, no delay
    assert [(m.severity, m.text) for m in msgs if m.get_type() == "STATUSTEXT"] == [
        (2, "Geofence: exceeding maximum distance to Home"), (2, "Failsafe activated")]
    cm = [m for m in msgs if m.get_type() == "CURRENT_MODE"]
    assert len(cm) == 1 and cm[0].custom_mode == NavState.AUTO_LOITER.custom_mode
    assert ap.takeover.kind == EventKind.GEOFENCE_BREACH


@pytest.mark.parametrize("action,expected", [(1, []), (3, [NavState.AUTO_LOITER, NavState.AUTO_RTL]),
                                             (5, [NavState.AUTO_LOITER, NavState.AUTO_LAND])])
def test_geofence_actions(action, expected):
    plant, target, t_entry, _ = fly_offboard(
        [{"kind": "geofence_breach", "fence": "max_altitude", "after_mode": "OFFBOARD", "after_s": 0.5}],
        has_rc=False, px4={"GF_ACTION": action})
    ap = plant.autopilot
    stream(plant, target, 6.0)
    assert [m for _, m in changes_since(ap, t_entry + 0.01)] == expected
    assert texts_since(ap, t_entry + 0.01)[0] == (2, "Geofence: exceeding maximum altitude above Home")
    assert (ap.takeover is None) == (expected == [])


# ---------------------------------------------------------------------- triggers
def test_at_s_and_the_nth_entry_with_after_s_each_fire_once():
    plant, target, t_first, _ = fly_offboard(
        [{"kind": "battery_low", "at_s": 6.5},
         {"kind": "battery_low", "level": "critical", "after_mode": "OFFBOARD", "count": 2, "after_s": 0.3}])
    ap = plant.autopilot
    for _ in range(3):  # leave OFFBOARD and come back, three times
        stream(plant, target, 0.5)
        assert ap.request_nav(NavState.AUTO_LOITER).ok
        stream(plant, target, 0.5)
        assert ap.request_nav(NavState.OFFBOARD).ok
    stream(plant, target, 1.0)
    entries = [t for t, m in ap.mode_changes if m == NavState.OFFBOARD]
    assert len(entries) == 4
    (t1, e1), (t2, e2) = sorted(ap.fired_events, key=lambda f: f[0])
    assert e1.at_s == 6.5 and near(t1, 6.5)
    assert e2.count == 2 and near(t2, entries[1] + 0.3)
    assert [text for _, text in texts_since(ap, 0.0) if "battery" in text] == ["Low battery", "Critical battery"]


def test_an_event_at_a_time_fires_on_the_ground_too():
    plant = Plant(scenario([{"kind": "battery_low", "at_s": 1.234}], has_rc=False))
    plant.advance_to(2.0)
    (t, ev), = plant.autopilot.fired_events
    assert near(t, 1.234) and ev.kind == EventKind.BATTERY_LOW


# ---------------------------------------------------------------------- the spy
def test_the_protocol_counts_what_the_companion_sent_after_the_takeover():
    plant, target, t_entry, proto = fly_offboard([{"kind": "gcs_mode", "after_mode": "OFFBOARD", "after_s": 0.5}],
                                                 has_rc=False, protocol=True)
    ap = plant.autopilot
    sp = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 2531, 0, 0, -2.5,
                                                         1.0, 0.0, 0, 0, 0, 0, 0, 0).pack(GCS)
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(GCS)
    ts = M.MAVLink_timesync_message(0, 123).pack(GCS)
    cmd = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HOME_POSITION,
                                         0, 0, 0, 0, 0, 0).pack(GCS)
    param = M.MAVLink_param_set_message(1, 1, b"MPC_XY_P", 0.9, M.MAV_PARAM_TYPE_REAL32).pack(GCS)
    manual = M.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0).pack(GCS)  # a type the plant skips unread
    proto.poll()
    for f in (sp, hb, ts, cmd):  # before the takeover: not counted
        proto.receive_datagram(f)
    while ap.takeover is None:
        proto.receive_datagram(sp)
        plant.advance(SETPOINT_PERIOD_S)
    assert proto.after_takeover == {} and proto.takeover_notified_us is None
    proto.receive_datagram(sp)  # after the takeover, before the plant could show it
    msgs = decode(proto.poll())
    assert any(m.get_type() == "CURRENT_MODE" for m in msgs) and proto.takeover_notified_us == plant.time_us
    for f in (sp, hb, ts, cmd, param, manual, hb + sp):
        proto.receive_datagram(f)
    assert proto.after_takeover == {"SET_POSITION_TARGET_LOCAL_NED": 3, "COMMAND_LONG": 1, "PARAM_SET": 1,
                                    "MANUAL_CONTROL": 1}
    assert proto.after_takeover_notice == {"SET_POSITION_TARGET_LOCAL_NED": 2, "COMMAND_LONG": 1, "PARAM_SET": 1,
                                           "MANUAL_CONTROL": 1}


def test_no_takeover_without_events_counts_nothing():
    plant, target, t_entry, proto = fly_offboard([], has_rc=False, protocol=True)
    proto.receive_datagram(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0).pack(GCS))
    assert plant.autopilot.takeover_at_s is None and proto.after_takeover == {}


# ---------------------------------------------------------------------- scenario files
BAD = [
    ({"events": [{"kind": "rc_switch", "at_s": 1.0}]}, "events[0].kind: must be one of rc_mode_switch, gcs_mode"),
    ({"events": [{"at_s": 1.0}]}, "events[0].kind: missing"),
    ({"events": [{"kind": "gcs_mode", "mode": "LOITER", "at_s": 1.0}]}, "events[0].mode: must be 'POSCTL'"),
    ({"events": [{"kind": "gcs_mode", "after_mode": "Offboard"}]}, "events[0].after_mode: must be 'POSCTL'"),
    ({"events": [{"kind": "gcs_mode", "at_s": 1.0, "after_mode": "OFFBOARD"}]},
     "events[0].after_mode: give at_s or after_mode, not both"),
    ({"events": [{"kind": "gcs_mode"}]}, "events[0]: needs a trigger"),
    ({"events": [{"kind": "gcs_mode", "at_s": 1.0, "after_s": 2.0}]}, "events[0].after_s: only with after_mode"),
    ({"events": [{"kind": "gcs_mode", "after_mode": "OFFBOARD", "count": 0}]}, "events[0].count: must be >= 1"),
    ({"events": [{"kind": "gcs_mode", "at_s": -1.0}]}, "events[0].at_s: must be >= 0"),
    ({"events": [{"kind": "gcs_mode", "at_s": 1.0, "level": "low"}]}, "events[0].level: not a field of a gcs_mode"),
    ({"events": [{"kind": "battery_low", "at_s": 1.0, "level": "empty"}]}, "events[0].level: must be 'low'"),
    ({"events": [{"kind": "geofence_breach", "at_s": 1.0, "fence": "polygon"}]}, "events[0].fence: must be"),
    ({"events": [{"kind": "disarm", "at_s": 1.0, "when": 2}]}, "events[0].when: unknown key"),
    ({"events": [{"kind": "rc_loss", "at_s": 1.0}]}, "events[0].kind: rc_loss needs has_rc = true"),
    ({"events": [{"kind": "gcs_mode", "at_s": 1.0}, {"kind": "rc_mode_switch", "at_s": 2.0}]},
     "events[1].kind: rc_mode_switch needs has_rc = true"),
    ({"events": {"kind": "gcs_mode", "at_s": 1.0}}, "events: must be an array of tables"),
    ({"has_rc": 1}, "has_rc: must be true or false"),
]


@pytest.mark.parametrize("data,message", BAD)
def test_bad_events_are_refused_naming_the_key(data, message):
    with pytest.raises(ScenarioError) as exc:
        scenario_from_mapping(data)
    assert str(exc.value).startswith(message) and "\n" not in str(exc.value)


def test_a_bad_event_in_a_file_names_the_file_and_line(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('name = "x"\nhas_rc = true\n\n[[events]]\nkind = "rc_mode_switch"\nafter_mode = "OFFBORD"\n')
    with pytest.raises(ScenarioError, match=r"bad\.toml:6: events\[0\]\.after_mode: must be 'POSCTL'"):
        load_scenario(f)


def test_events_are_taken_with_their_defaults():
    s = scenario([{"kind": "rc_mode_switch", "after_mode": "OFFBOARD", "after_s": 15.0},
                  {"kind": "gcs_mode", "at_s": 30.0}, {"kind": "battery_low", "at_s": 40.0}])
    a, b, c = s.events
    assert (a.kind, a.target_mode, a.count, a.after_s, math.isnan(a.at_s)) == \
        (EventKind.RC_MODE_SWITCH, "POSCTL", 1, 15.0, True)
    assert (b.target_mode, b.at_s, b.after_mode) == ("AUTO_LOITER", 30.0, "")
    assert c.level == "low" and c.target_mode == ""
    assert a.describe() == "rc_mode_switch POSCTL 15 s after OFFBOARD #1"
    assert b.describe() == "gcs_mode AUTO_LOITER at 30 s"


def test_the_pilot_takeover_scenario():
    s = load_scenario(ROOT / "scenarios" / "pilot_takeover.toml")
    (ev,) = s.events
    assert s.has_rc and ev.kind == EventKind.RC_MODE_SWITCH and ev.target_mode == "POSCTL"
    assert ev.after_mode == "OFFBOARD" and ev.count == 1 and ev.after_s == 15.0
    d = Scenario()  # the reference scenario's values are the defaults
    assert (s.vehicle, s.payload, s.wind, s.noise, s.initial, s.home, s.px4, s.seed) == \
        (d.vehicle, d.payload, d.wind, d.noise, d.initial, d.home, d.px4, d.seed)


def test_without_rc_position_cannot_be_armed_in_nor_switched_to_in_flight():
    """PX4 (mode_requirements.cpp, modeCheck.cpp, UserModeIntention.cpp): Position needs manual
    control. Disarmed the switch is accepted, but arming in it is denied; armed it is refused."""
    from swingdamp.sim.autopilot import Autopilot, Result
    from swingdamp.sim.params import VehicleParams

    ap = Autopilot(VehicleParams())
    ap.t_s = 5.0
    assert ap.set_mode(3, 0).result == Result.ACCEPTED and ap.nav_state == NavState.POSCTL
    out = ap.arm()
    assert out.result == Result.TEMPORARILY_REJECTED and out.text == "Preflight Fail: No manual control input"
    assert ap.set_mode(4, 3).ok and ap.arm().ok
    refused = ap.set_mode(3, 0)
    assert refused.result == Result.TEMPORARILY_REJECTED and ap.nav_state == NavState.AUTO_LOITER
    with_rc = Autopilot(VehicleParams(), has_rc=True)
    with_rc.t_s = 5.0
    assert with_rc.arm().ok and with_rc.set_mode(3, 0).ok and with_rc.nav_state == NavState.POSCTL
