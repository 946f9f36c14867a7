"""Simulated autopilot logic (sim/flight_controller.py) on the real plant
(companion.sim.quadrotor.QuadrotorPlant), and the emulator stepped on the sim clock."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from companion.drivers.base import FlightMode
from companion.sim.flight_controller import (
    CommandResult,
    FcMode,
    FlightController,
    FlightControllerParams,
    PlatformPlantPort,
    _clip1,
)
from companion.sim.quadrotor import QuadrotorParams, QuadrotorPlant
from companion.sim.vehicle_emulator import VehicleEmulator

QP = QuadrotorParams()
W = QP.mass_kg * QP.gravity_m_s2
FCP = FlightControllerParams(mass_kg=QP.mass_kg, gravity_m_s2=QP.gravity_m_s2)


def airborne(z: float = 5.0) -> tuple[QuadrotorPlant, FlightController]:
    plant = QuadrotorPlant(QP, position_m=(0.0, 0.0, z), ground=False)
    fc = FlightController(plant, FCP)
    fc.armed = True
    fc.mode = FcMode.OFFBOARD
    return plant, fc


def run_for(fc: FlightController, seconds: float, hz: float, each: object = None) -> None:
    for _ in range(round(seconds * hz)):
        if callable(each):
            each()
        fc.update(1.0 / hz)


def test_plant_satisfies_port() -> None:
    assert isinstance(QuadrotorPlant(QP), PlatformPlantPort)


@pytest.mark.parametrize("hz", [250.0, 500.0])
@pytest.mark.parametrize("axis,step", [(0, 0.2), (1, -0.15), (0, 0.05)])
def test_attitude_loop_settles_fast_and_well_damped(hz: float, axis: int, step: float) -> None:
    plant, fc = airborne()
    target = [0.0, 0.0, 0.0]
    target[axis] = step
    hist: list[float] = []
    for _ in range(round(0.5 * hz)):
        fc.attitude_setpoint(target, thrust_n=W)
        fc.update(1.0 / hz)
        hist.append(float(plant.attitude_rad[axis]))
    h = np.array(hist)
    outside = np.nonzero(np.abs(h - step) > 0.02 * abs(step))[0]
    settle_s = (outside[-1] + 1) / hz
    overshoot = float(np.max(h / step)) - 1.0
    assert settle_s < 0.2, settle_s
    assert overshoot < 0.03, overshoot
    other = [a for a in range(3) if a != axis]
    assert np.max(np.abs(np.array(plant.attitude_rad)[other])) < 1e-3


def test_attitude_loop_tracks_yaw_and_rate_feed_forward() -> None:
    plant, fc = airborne()
    run_for(fc, 0.6, 250.0, lambda: fc.attitude_setpoint((0.0, 0.0, 0.4), thrust_n=W))
    assert float(plant.attitude_rad[2]) == pytest.approx(0.4, abs=0.01)
    # constant yaw-rate feed-forward: the vehicle turns at that rate
    yaw0 = float(plant.attitude_rad[2])
    t0 = plant.t_s
    yaw_ref = [yaw0]

    def sp() -> None:
        yaw_ref[0] = yaw0 + 0.5 * (plant.t_s - t0)
        fc.attitude_setpoint((0.0, 0.0, yaw_ref[0]), thrust_n=W, body_rate_rad_s=(0.0, 0.0, 0.5))

    run_for(fc, 1.0, 250.0, sp)
    assert float(plant.body_rate_rad_s[2]) == pytest.approx(0.5, abs=0.02)
    assert float(plant.attitude_rad[2]) == pytest.approx(yaw_ref[0], abs=0.02)


def test_thrust_torque_pass_through() -> None:
    plant, fc = airborne()
    fc.thrust_torque_setpoint(W, (0.1, 0.0, 0.0))
    fc.update(0.01)
    assert fc.last_thrust_n == W and fc.last_torque_nm == (0.1, 0.0, 0.0)
    # p_dot = tau / Ixx for a body at rest
    assert float(plant.body_rate_rad_s[0]) == pytest.approx(0.1 / QP.inertia_kg_m2[0] * 0.01, rel=1e-3)


def test_arming_checks() -> None:
    plant = QuadrotorPlant(QP, position_m=(0.0, 0.0, 0.0))
    fc = FlightController(plant, FCP)
    fc.set_mode(FlightMode.HOLD)
    assert fc.arm()[0] is CommandResult.ACCEPTED
    assert fc.disarm()[0] is CommandResult.ACCEPTED
    # airborne: not landed
    plant2 = QuadrotorPlant(QP, position_m=(0.0, 0.0, 3.0), ground=False)
    res, text = FlightController(plant2, FCP).arm()
    assert res is CommandResult.DENIED and "not landed" in text
    # tilted on a surface (no ground model levelling it)
    plant3 = QuadrotorPlant(QP, position_m=(0.0, 0.0, 0.0), ground=False)
    plant3.set_state(attitude_rad=(0.5, 0.0, 0.0))
    res, text = FlightController(plant3, FCP).arm()
    assert res is CommandResult.DENIED and "level" in text


def test_offboard_needs_stream_for_mode_and_arming() -> None:
    plant = QuadrotorPlant(QP)
    fc = FlightController(plant, FCP)
    assert fc.set_mode(FlightMode.OFFBOARD)[0] is CommandResult.DENIED
    fc.attitude_setpoint((0.0, 0.0, 0.0), thrust_n=0.0)
    assert fc.set_mode(FlightMode.OFFBOARD)[0] is CommandResult.ACCEPTED
    run_for(fc, 1.1, 100.0)  # stream stops: > COM_OF_LOSS_T
    assert fc.arm()[0] is CommandResult.DENIED


def test_offboard_loss_switches_to_hold_after_com_of_loss_t() -> None:
    plant, fc = airborne()
    fc.attitude_setpoint((0.0, 0.0, 0.0), thrust_n=W)
    t_last = plant.t_s
    while fc.mode is FcMode.OFFBOARD and plant.t_s < 3.0:
        fc.update(0.004)
    assert fc.mode is FcMode.HOLD
    assert plant.t_s - t_last == pytest.approx(1.0, abs=0.01)
    assert any("Offboard lost" in t for _, t in fc.events)
    z = float(plant.position_m[2])
    run_for(fc, 2.0, 250.0)
    assert float(plant.position_m[2]) == pytest.approx(z, abs=0.2)  # holds


def test_offboard_loss_land_action_and_ardupilot_style_timeout() -> None:
    plant, fc = airborne()
    fc.params = FlightControllerParams(mass_kg=QP.mass_kg, gravity_m_s2=QP.gravity_m_s2,
                                       offboard_loss_action=FlightMode.LAND)
    fc.attitude_setpoint((0.0, 0.0, 0.0), thrust_n=W)
    run_for(fc, 1.2, 250.0)
    assert fc.mode is FcMode.LAND
    # ArduCopter GUIDED: no mode change, level and hold altitude after GUID_TIMEOUT
    plant, fc = airborne()
    fc.params = FlightControllerParams(mass_kg=QP.mass_kg, gravity_m_s2=QP.gravity_m_s2,
                                       offboard_loss_timeout_s=3.0, offboard_loss_action=None)
    fc.attitude_setpoint((0.1, 0.0, 0.0), thrust_n=W)
    run_for(fc, 5.0, 250.0)
    assert fc.mode is FcMode.OFFBOARD
    assert abs(float(plant.attitude_rad[0])) < 0.02


def test_takeoff_hold_land_autodisarm() -> None:
    plant = QuadrotorPlant(QP)
    fc = FlightController(plant, FlightControllerParams(mass_kg=QP.mass_kg, gravity_m_s2=QP.gravity_m_s2,
                                                        auto_disarm_s=0.5))
    assert fc.takeoff(1.5)[0] is CommandResult.DENIED  # disarmed
    fc.set_mode(FlightMode.HOLD)
    fc.arm()
    assert fc.takeoff(1.5)[0] is CommandResult.ACCEPTED and fc.mode is FcMode.TAKEOFF
    run_for(fc, 4.0, 250.0)
    assert fc.mode is FcMode.HOLD
    assert float(plant.position_m[2]) == pytest.approx(1.5, abs=0.1)
    assert np.linalg.norm(plant.position_m[:2]) < 0.05
    fc.land()
    t0 = plant.t_s
    while fc.armed and plant.t_s - t0 < 6.0:
        fc.update(0.004)
    assert not fc.armed and plant.on_ground
    assert plant.t_s - t0 < 1.5 / FCP.land_speed_m_s + 1.5


def test_return_flies_home_then_lands() -> None:
    plant = QuadrotorPlant(QP, position_m=(0.0, 0.0, 0.0))
    fc = FlightController(plant, FCP)
    fc.set_mode(FlightMode.HOLD)
    fc.arm()
    plant.on_ground = False
    plant.set_state(position_m=(2.0, -1.0, 2.0))
    fc.set_mode(FlightMode.RETURN)
    run_for(fc, 6.0, 250.0)
    assert fc.mode is FcMode.LAND
    assert np.linalg.norm(plant.position_m[:2]) < 0.35


def test_disarm_in_air_refused_unless_forced() -> None:
    _plant, fc = airborne()
    assert fc.disarm()[0] is CommandResult.DENIED
    assert fc.disarm(force=True)[0] is CommandResult.ACCEPTED and not fc.armed


def test_emulator_stepped_externally_on_the_sim_clock() -> None:
    """realtime=False: the owner drives time with step(); streams follow sim time."""

    async def main() -> None:
        emu = VehicleEmulator(QuadrotorPlant(QP), realtime=False, fc_params=FCP)
        await emu.start()
        try:
            emu.step(2.0)
            assert emu.sim_time_s == pytest.approx(2.0, abs=1e-6)
            emu.fc.set_mode(FlightMode.HOLD)
            emu.fc.arm()
            emu.fc.takeoff(1.0)
            emu.step(3.0)
            assert float(emu.plant.position_m[2]) == pytest.approx(1.0, abs=0.1)
            assert emu.custom_mode() == (4 << 16 | 3 << 24)
            emu.go_silent(1.0)
            assert emu.silent
            emu.step(1.02)
            assert not emu.silent
        finally:
            await emu.stop()

    asyncio.run(main())


def test_emulator_rejects_non_unit_quaternion_as_ardupilot() -> None:
    """Unit-length check within 1e-3 (ArduCopter), and 'ignore throttle' rejected."""
    from pymavlink.dialects.v20 import common as mavlink

    emu = VehicleEmulator(QuadrotorPlant(QP), flavour="ardupilot", realtime=False)
    emu.fc.set_mode(FlightMode.OFFBOARD)

    class Sink:
        def write(self, _b: bytes) -> None:
            pass

    p = mavlink.MAVLink(Sink(), srcSystem=1, srcComponent=191)
    q_bad = [1.002, 0.0, 0.0, 0.0]
    src = ("127.0.0.1", 1)
    emu.receive_datagram(p.set_attitude_target_encode(0, 1, 1, 7, q_bad, 0, 0, 0, 0.5).pack(p), src)
    assert emu.stats["setpoint_bad_quaternion"] == 1 and emu.fc._att_sp is None
    emu.receive_datagram(p.set_attitude_target_encode(0, 1, 1, 7 | 64, [1, 0, 0, 0], 0, 0, 0, 0.5).pack(p),
                         ("127.0.0.1", 1))
    assert emu.stats["setpoint_ignore_throttle"] == 1 and emu.fc._att_sp is None
    q_ok = [math.sqrt(1 - 0.0004**2), 0.0004, 0.0, 0.0]
    emu.receive_datagram(p.set_attitude_target_encode(0, 1, 1, 7, q_ok, 0, 0, 0, 0.5).pack(p), src)
    assert emu.fc._att_sp is not None and emu.fc._att_sp.thrust_n == pytest.approx(W)


def test_scalar_clip_is_numpys_to_the_bit() -> None:
    """The flight controller's scalar clip gives np.clip's value and sign of zero, NaN kept."""
    rng = np.random.default_rng(3)
    values = [math.nan, 0.0, -0.0, 1.0, -1.0, 4.0, -4.0, math.inf, -math.inf, 1e-300, -1e-300,
              *rng.uniform(-10.0, 10.0, 100).tolist()]
    bounds = [(-4.0, 4.0), (-0.0, 0.0), (0.0, 0.0), (-0.0, -0.0), (0.0, -0.0), (-6.867, 6.0),
              (-0.0, 1.0), (0.0, 1.0), (-1.0, -0.0), (-1.0, 0.0)]
    for lo, hi in bounds:
        for x in values:
            for v in (x, np.float64(x)):
                want, got = float(np.clip(v, lo, hi)), _clip1(v, lo, hi)
                assert (math.isnan(want) and math.isnan(got)) or (
                    want == got and math.copysign(1.0, want) == math.copysign(1.0, got)
                ), (v, lo, hi, want, got)
