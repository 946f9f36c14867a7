"""The safety supervisor's rules one by one (pure: health samples in, reactions out)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from companion.drivers.base import FlightMode
from companion.mission.runner import MissionRunner
from companion.profiles.app_profile import GeofenceCfg, SafetyCfg, SafetyReactions
from companion.safety.supervisor import (
    HANDED_OVER,
    Fault,
    HealthSample,
    PlatformAction,
    Reaction,
    SafetySupervisor,
)

LIMITS_C = (80.0, 80.0, 80.0)


def healthy(t: float, **changes: object) -> HealthSample:
    """A sample with nothing wrong at time ``t`` (fresh sequence numbers every ms)."""
    k = round(t * 1000)
    sample = HealthSample(
        t_s=t,
        link_ok=True,
        telemetry_seq=k,
        armed=True,
        mode=FlightMode.OFFBOARD,
        commanding_platform=True,
        battery_v=16.0,
        position_m=(1.0, 0.0, 1.0),
        force_seq=k,
        force_n=3.0,
        arm_active=True,
        joint_reply_age_s=(0.001, 0.001, 0.001),
        joint_error_code=(0, 0, 0),
        joint_temperature_c=(40.0, 40.0, 40.0),
        arm_missed_periods=0,
    )
    return dataclasses.replace(sample, **changes)  # type: ignore[arg-type]


def run(sup: SafetySupervisor, samples: list[HealthSample]) -> list[Reaction]:
    out: list[Reaction] = []
    for s in samples:
        out += sup.check(s)
    return out


def supervisor(**cfg: object) -> SafetySupervisor:
    return SafetySupervisor(SafetyCfg(**cfg), LIMITS_C, on_stop="land")  # type: ignore[arg-type]


def test_a_healthy_flight_raises_nothing() -> None:
    sup = supervisor()
    assert run(sup, [healthy(i * 0.001) for i in range(2000)]) == []


# ---------------------------------------------------------------- link
def test_link_loss_from_the_heartbeat_only_after_the_link_was_up() -> None:
    sup = supervisor()
    assert run(sup, [healthy(0.0, link_ok=False)]) == []  # never up: preflight's business
    reactions = run(sup, [healthy(0.001), healthy(0.002, link_ok=False)])
    assert [r.fault for r in reactions] == [Fault.LINK_LOSS]
    r = reactions[0]
    assert r.stop_platform and r.platform is PlatformAction.LAND and r.platform_after_s == 2.0
    assert "heartbeat" in r.reason


def test_link_loss_from_stale_telemetry_after_the_timeout() -> None:
    sup = supervisor(telemetry_timeout_s=0.02, contact_pose_stale_s=0.01)
    frozen = [healthy(0.001 * i, telemetry_seq=5) for i in range(5, 26)]  # 20 ms unchanged
    assert run(sup, frozen) == []
    reactions = run(sup, [healthy(0.0261, telemetry_seq=5)])
    assert [r.fault for r in reactions] == [Fault.LINK_LOSS]
    assert "no vehicle telemetry for 0.021 s" in reactions[0].reason


def test_pressing_on_a_stale_pose_reacts_before_the_link_loss() -> None:
    sup = supervisor(telemetry_timeout_s=0.02, contact_pose_stale_s=0.005)
    # not pressing (flying, or releasing): a pose held 10 ms is no fault yet
    assert run(sup, [healthy(0.001 * i, telemetry_seq=5) for i in range(5, 16)]) == []
    sup = supervisor(telemetry_timeout_s=0.02, contact_pose_stale_s=0.005)
    pressing = [healthy(0.001 * i, telemetry_seq=5, pressing=True) for i in range(5, 11)]  # 5 ms held
    assert run(sup, pressing) == []
    (stale,) = run(sup, [healthy(0.0111, telemetry_seq=5, pressing=True)])
    assert stale.fault is Fault.POSE_STALE and stale.retract_at_once and not stale.stop_platform
    assert stale.platform is PlatformAction.LAND  # on_stop
    assert "pressing on a pose 6.1 ms old (limit 5 ms)" in stale.reason
    # reported once; the link loss still follows at the telemetry timeout
    assert run(sup, [healthy(0.001 * i, telemetry_seq=5, pressing=True) for i in range(12, 26)]) == []
    (lost,) = run(sup, [healthy(0.0251, telemetry_seq=5, pressing=True)])
    assert lost.fault is Fault.LINK_LOSS and lost.stop_platform and lost.retract_at_once


def test_a_fresh_pose_while_pressing_is_no_fault() -> None:
    sup = supervisor(contact_pose_stale_s=0.002)
    assert run(sup, [healthy(0.001 * i, pressing=True) for i in range(500)]) == []
    # a pose held for just under the limit, then a new one: the clock starts again
    held = [healthy(0.001 * i, telemetry_seq=7, pressing=True) for i in range(7, 9)]
    assert run(sup, [*held, healthy(0.009, telemetry_seq=9, pressing=True)]) == []


def test_only_a_hand_over_or_a_stale_pose_retracts_at_once() -> None:
    for fault in Fault:
        r = Reaction(0.0, fault, "", PlatformAction.HOLD, stop_platform=fault.value in HANDED_OVER)
        assert r.retract_at_once == (fault.value in HANDED_OVER or fault is Fault.POSE_STALE)


def test_non_finite_telemetry_is_a_link_loss_not_a_geofence() -> None:
    reactions = run(supervisor(), [healthy(0.0, position_m=(math.nan, 0.0, 1.0))])
    assert [r.fault for r in reactions] == [Fault.LINK_LOSS]


# ---------------------------------------------------------------- pilot
def test_pilot_takeover_once_offboard_was_seen() -> None:
    sup = supervisor()
    # before offboard (the arm phase streams setpoints in manual): not a takeover
    assert run(sup, [healthy(0.0, mode=FlightMode.MANUAL)]) == []
    reactions = run(sup, [healthy(0.001), healthy(0.002, mode=FlightMode.HOLD)])
    assert [r.fault for r in reactions] == [Fault.PILOT_TAKEOVER]
    assert reactions[0].platform is PlatformAction.PILOT and reactions[0].stop_platform


def test_leaving_offboard_when_the_companion_asked_for_it_is_no_takeover() -> None:
    sup = supervisor()
    samples = [healthy(0.0), healthy(0.001, commanding_platform=False, mode=FlightMode.LAND)]
    assert run(sup, samples) == []


# ---------------------------------------------------------------- contact
def test_contact_force_and_penetration_limits() -> None:
    sup = supervisor()
    assert sup.check_contact(0.0, 5.0, 5.0, 0.003, 0.003) is None  # at the limits: fine
    force = sup.check_contact(0.001, 5.01, 5.0, 0.0, 0.003)
    assert force is not None and force.fault is Fault.CONTACT_FORCE and "5.01 N above 5 N" in force.reason
    pen = sup.check_contact(0.002, 1.0, 5.0, 0.0031, 0.003)
    assert pen is not None and pen.fault is Fault.PENETRATION and "3.10 mm above 3 mm" in pen.reason


# ---------------------------------------------------------------- force sensor
def test_a_force_sensor_silent_for_the_stale_time_is_a_fault() -> None:
    sup = supervisor(force_stale_s=0.010)
    assert run(sup, [healthy(0.0)]) == []
    assert run(sup, [healthy(0.001 * i, force_seq=0) for i in range(1, 11)]) == []  # 10 ms: not yet
    reactions = run(sup, [healthy(0.011, force_seq=0)])
    assert [r.fault for r in reactions] == [Fault.FORCE_SENSOR]
    assert not reactions[0].force_valid and "no force sample for 11.0 ms" in reactions[0].reason


def test_a_nan_force_reading_is_a_fault() -> None:
    reactions = run(supervisor(), [healthy(0.0), healthy(0.001, force_n=math.nan)])
    assert [r.fault for r in reactions] == [Fault.FORCE_SENSOR] and not reactions[0].force_valid


@pytest.mark.parametrize(("step_n", "fault"), [(9.9, False), (10.1, True), (-10.1, True)])
def test_an_implausible_force_jump_is_a_fault(step_n: float, fault: bool) -> None:
    reactions = run(supervisor(force_jump_n=10.0), [healthy(0.0), healthy(0.001, force_n=3.0 + step_n)])
    assert [r.fault for r in reactions] == ([Fault.FORCE_SENSOR] if fault else [])


# ---------------------------------------------------------------- servos
def test_a_silent_servo_switches_off_that_joint() -> None:
    sup = supervisor(servo_silent_s=0.02)
    reactions = run(sup, [healthy(0.001 * i, joint_reply_age_s=(0.001, 0.001 * i, 0.001)) for i in range(40)])
    assert [(r.fault, r.joint) for r in reactions] == [(Fault.SERVO, 1)]
    assert reactions[0].stop_platform and "joint 1 silent" in reactions[0].reason


def test_servo_silence_is_not_judged_right_after_the_servos_were_enabled() -> None:
    sup = supervisor(servo_silent_s=0.02)
    # the arm was off: replies are old when it starts; the first 20 ms are not judged
    samples = [healthy(0.0, arm_active=False, joint_reply_age_s=(5.0, 5.0, 5.0))]
    samples += [healthy(0.001 * i, joint_reply_age_s=(0.03, 0.03, 0.03)) for i in range(1, 21)]
    assert run(sup, samples) == []


def test_servo_error_code_and_temperature_each_name_their_joint() -> None:
    sup = supervisor()
    reactions = run(sup, [healthy(0.0, joint_error_code=(0, 0, 7)),
                          healthy(0.001, joint_error_code=(0, 0, 7), joint_temperature_c=(81.0, 40.0, 40.0))])
    assert [(r.fault, r.joint) for r in reactions] == [(Fault.SERVO, 2), (Fault.SERVO, 0)]
    assert "error code 7" in reactions[0].reason and "81 °C" in reactions[1].reason


# ---------------------------------------------------------------- controller, loop, battery, fence
@pytest.mark.parametrize("torque", [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, -math.inf)])
def test_a_non_finite_torque_is_a_controller_fault(torque: tuple[float, float, float]) -> None:
    sup = supervisor()
    assert sup.check_command(0.0, (0.1, -0.2, 0.3)) is None
    r = sup.check_command(0.001, torque)
    assert r is not None and r.fault is Fault.CONTROLLER


def test_a_law_that_raised_is_a_controller_fault() -> None:
    r = supervisor().check_command(0.0, (0.0, 0.0, 0.0), error="SingularJacobianError: det 1e-18")
    assert r is not None and "SingularJacobianError" in r.reason


def test_a_loop_overrun_streak() -> None:
    sup = supervisor(overrun_streak=5)
    assert run(sup, [healthy(0.0, arm_missed_periods=4)]) == []
    reactions = run(sup, [healthy(0.001, arm_missed_periods=5)])
    assert [r.fault for r in reactions] == [Fault.LOOP_OVERRUN] and reactions[0].stop_platform


def test_a_low_battery_needs_to_stay_low() -> None:
    sup = supervisor(battery_min_v=14.0, battery_low_s=0.5)
    dips = [healthy(0.1 * i, battery_v=13.5) for i in range(5)] + [healthy(0.5, battery_v=14.2)]
    assert run(sup, dips) == []  # 0.4 s below, then back up: a sag, not a flat battery
    assert run(sup, [healthy(0.6, battery_v=math.nan)]) == []  # unknown: no judgement
    low = [healthy(1.0 + 0.1 * i, battery_v=13.5) for i in range(6)]
    reactions = run(sup, low)
    assert [r.fault for r in reactions] == [Fault.BATTERY_LOW]
    assert reactions[0].t_s == pytest.approx(1.5) and reactions[0].platform is PlatformAction.LAND


def test_leaving_the_geofence() -> None:
    sup = SafetySupervisor(
        SafetyCfg(geofence=GeofenceCfg(min_m=(-1.0, -1.0, -0.5), max_m=(2.5, 1.0, 4.0))), LIMITS_C)
    assert run(sup, [healthy(0.0, position_m=(2.5, 1.0, 4.0))]) == []  # on the boundary: inside
    reactions = run(sup, [healthy(0.001, position_m=(1.0, -1.01, 1.0))])
    assert [r.fault for r in reactions] == [Fault.GEOFENCE] and "y = -1.01 m" in reactions[0].reason
    assert reactions[0].platform is PlatformAction.HOLD


# ---------------------------------------------------------------- reporting and configuration
def test_each_fault_is_reported_once() -> None:
    sup = supervisor()
    samples = [healthy(0.001 * i, force_n=math.nan) for i in range(10)]
    assert len(run(sup, samples)) == 1
    assert (Fault.FORCE_SENSOR, None) in sup.reported


def test_the_platform_action_is_the_configured_one_and_on_stop_is_resolved() -> None:
    cfg = SafetyCfg(reactions=SafetyReactions(force_sensor="hold", geofence="land"))
    sup = SafetySupervisor(cfg, LIMITS_C, on_stop="land")
    r = run(sup, [healthy(0.0), healthy(0.001, force_n=math.nan)])[0]
    assert r.platform is PlatformAction.HOLD
    r2 = sup.check_command(0.002, (math.nan, 0.0, 0.0))  # controller: on_stop -> the app's land
    assert r2 is not None and r2.platform is PlatformAction.LAND
    r3 = run(sup, [healthy(0.003, position_m=(50.0, 0.0, 1.0))])[0]
    assert r3.platform is PlatformAction.LAND


def test_the_handed_over_faults_stop_the_platform_commands() -> None:
    sup = supervisor()
    r = sup.check_command(0.0, (math.nan, 0.0, 0.0))
    assert r is not None and not r.stop_platform and Fault.CONTROLLER.value not in HANDED_OVER
    assert {"link_loss", "pilot_takeover", "servo", "loop_overrun", "telemetry_implausible",
            "unexpected_disarm"} == HANDED_OVER


def test_reactions_describe_themselves() -> None:
    servo = Reaction(1.0, Fault.SERVO, "joint 2 at 95 °C", PlatformAction.HOLD, joint=2, stop_platform=True)
    assert servo.describe() == ("torque off joint 2, force to zero, retract the others; "
                                "stop commanding the platform; hold")
    link = Reaction(1.0, Fault.LINK_LOSS, "x", PlatformAction.LAND, stop_platform=True, platform_after_s=2.0)
    assert link.describe().endswith("stop commanding the platform; land after 2 s")
    assert Reaction(1.0, Fault.PILOT_TAKEOVER, "x", PlatformAction.PILOT).describe().endswith(
        "platform left to the pilot")
    d = servo.as_dict()
    assert d["fault"] == "servo" and d["joint"] == 2 and d["platform"] == "hold" and d["t_s"] == 1.0


def test_the_safe_sequence_merges_platform_actions_pilot_first() -> None:
    runner = MissionRunner.__new__(MissionRunner)  # only the plan is under test
    runner.on_stop = "hold"
    runner.reactions = []
    assert runner.platform_plan() == (PlatformAction.HOLD, -math.inf)
    runner.reactions = [Reaction(1.0, Fault.GEOFENCE, "x", PlatformAction.HOLD),
                        Reaction(2.0, Fault.LINK_LOSS, "x", PlatformAction.LAND, platform_after_s=2.0)]
    assert runner.platform_plan() == (PlatformAction.LAND, 4.0)
    runner.reactions.append(Reaction(3.0, Fault.PILOT_TAKEOVER, "x", PlatformAction.PILOT))
    assert runner.platform_plan()[0] is PlatformAction.PILOT


def test_the_safety_profile_refuses_a_ramp_longer_than_its_deadline() -> None:
    with pytest.raises(ValueError, match="force_ramp_s"):
        SafetyCfg(force_ramp_s=0.03, force_to_zero_s=0.02)
    with pytest.raises(ValueError, match="x: min_m must be below max_m"):
        GeofenceCfg(min_m=(1.0, -1.0, 0.0), max_m=(1.0, 1.0, 1.0))


def test_a_pose_stale_limit_not_below_the_link_loss_timeout_is_refused() -> None:
    with pytest.raises(ValueError, match=r"contact_pose_stale_s \(0.1 s\) must be below telemetry_timeout_s"):
        SafetyCfg(telemetry_timeout_s=0.1, contact_pose_stale_s=0.1)
