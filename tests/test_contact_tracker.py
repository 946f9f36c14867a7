"""The contact phase's per-tick logic (mission/contact.py) and the torque guard (safety/torque_guard.py),
with plain numbers: the pure pieces the arm loop calls."""

from __future__ import annotations

import math

import pytest

from companion.control.arm_kinematics import PlanarArmKinematics
from companion.control.wall_estimator import PenetrationMonitor, WallPositionEstimator
from companion.mission.contact import ContactState, ContactTracker
from companion.mission.phases import ForceProfile, HoldSegment, RampSegment
from companion.profiles.app_profile import SafetyCfg
from companion.safety.supervisor import Fault, SafetySupervisor
from companion.safety.torque_guard import TorqueGuard

KIN = PlanarArmKinematics((0.2, 0.2, 0.1))
Q = (0.5, 0.8, 0.3)
WALL_K = 1000.0


def _tracker() -> ContactTracker:
    state = ContactState(wall_x_m=1.0, tool_target=(0.4, -0.1, 0.0))
    profile = ForceProfile([RampSegment(type="ramp", to_n=5.0, duration_s=1.0),
                            HoldSegment(type="hold", duration_s=2.0)])
    state.start(10.0, profile, touch_force_n=0.3, touch_speed_m_s=0.01, touch_travel_m=0.03)
    return ContactTracker(state, KIN, WallPositionEstimator(900.0, 0.5), PenetrationMonitor(WALL_K))


def test_the_guarded_move_advances_until_the_touch_then_the_profile_starts() -> None:
    tr = _tracker()
    before = tr.target(10.5, 0.001, 0.1, 0.6, Q)
    assert before.wall_x_m == pytest.approx(1.0 + 0.005)  # 0.5 s at 10 mm/s past the assumed wall
    assert before.force_n == 0.0  # no force before the touch
    touch = tr.target(10.6, 0.001, 0.4, 0.6, Q)
    tool_x = 0.6 + KIN.forward(Q)[0]
    assert tr.state.touched and tr.state.force_t0 == 10.6
    assert tr.state.wall_x_m == pytest.approx(tool_x - 0.4 / WALL_K)  # less the wall's deflection
    assert touch.wall_x_m == pytest.approx(tr.state.wall_x_m)  # the search stops at the touch
    later = tr.target(11.6, 0.001, 4.0, 0.6, Q)
    assert later.force_n == pytest.approx(5.0)  # the ramp's end, 1 s after the touch


def test_the_wall_estimate_learns_only_while_pressing_and_not_releasing() -> None:
    tr = _tracker()
    tr.target(10.1, 0.001, 0.5, 0.6, Q)  # touch at 10.1 s
    tr.target(10.15, 0.001, 0.0, 0.6, Q)  # commanded force still below 0.5 N: nothing learnt
    assert tr.wall_estimator.offset_m == 0.0
    tr.target(11.5, 0.001, 4.0, 0.6, Q)  # 5 N commanded, 4 N measured: the wall is further away
    learnt = tr.wall_estimator.offset_m
    assert learnt > 0.0
    tr.state.start_release(11.6, 0.5)
    tr.target(11.7, 0.001, 4.0, 0.6, Q)
    assert tr.wall_estimator.offset_m == learnt


def test_a_safety_release_ramps_to_zero_backs_off_and_ends_the_search() -> None:
    tr = _tracker()  # still searching
    tr.state.start_safety_release(10.2, ramp_s=0.005, backoff_m=0.02, backoff_s=0.2)
    assert tr.state.touched and tr.state.releasing
    target = tr.target(10.5, 0.001, 0.0, 0.6, Q)
    assert target.force_n == 0.0
    assert target.wall_x_m == pytest.approx(1.0 - 0.02)  # backed off by the full 20 mm


def test_penetration_is_measured_from_the_touch_point() -> None:
    tr = _tracker()
    assert tr.penetration_m(1.0) == pytest.approx(1.0 - 1.03)  # before: the far end of the search
    tr.target(10.1, 0.001, 1.0, 0.6, Q)
    surface = tr.state.wall_x_m
    assert tr.penetration_m(surface + 0.002) == pytest.approx(0.002)


def _guard(hold_s: float = 0.01) -> TorqueGuard:
    cfg = SafetyCfg(controller_fault_hold_s=hold_s)
    return TorqueGuard(SafetySupervisor(cfg, (80.0, 80.0, 80.0)), hold_s)


def test_the_guard_holds_the_last_safe_torque_then_the_arm_goes_limp_once() -> None:
    guard = _guard(0.01)
    ok = (1.0, -2.0, 0.5)
    assert guard.check(0.0, ok, "", False) == (ok, [])
    torque, reactions = guard.check(0.001, (math.nan, 0.0, 0.0), "", False)
    assert torque == ok and [r.fault for r in reactions] == [Fault.CONTROLLER]
    torque, reactions = guard.check(0.010, (math.nan, 0.0, 0.0), "", False)
    assert torque == ok and reactions == []  # within the hold, reported once
    torque, reactions = guard.check(0.012, (math.nan, 0.0, 0.0), "", False)
    assert torque == (0.0, 0.0, 0.0)
    assert len(reactions) == 1 and reactions[0].all_joints_off and reactions[0].stop_platform
    _, reactions = guard.check(0.013, (math.nan, 0.0, 0.0), "", True)  # already limp
    assert reactions == []


def test_the_guard_forgets_a_failure_once_the_law_recovers() -> None:
    guard = _guard(0.01)
    guard.check(0.0, (1.0, 1.0, 1.0), "", False)
    guard.check(0.001, (0.0, 0.0, 0.0), "ZeroDivisionError: singular", False)
    assert guard.check(0.002, (2.0, 2.0, 2.0), "", False) == ((2.0, 2.0, 2.0), [])
    assert math.isnan(guard.failing_since)
