"""The ArduCopter and PX4 autopilot models (sim/autopilot_models.py) and their mode
semantics in the simulated flight controller, wind and gusts in the plant, and the x/y
loop's margin behind an attitude lag (companion.control.platform_controller)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control.platform_controller import attitude_lag_margin, axis_slopes
from companion.control.sliding_mode import ReachingGains, SurfaceGains
from companion.drivers.base import FlightMode
from companion.sim.autopilot_models import (
    ArduCopterAttitude,
    ArduCopterParams,
    AttitudeLoop,
    Px4Attitude,
    Px4Params,
    apply_parameters,
    parameter_names,
    sqrt_controller,
)
from companion.sim.disturbance import Wind
from companion.sim.flight_controller import FcMode, FlightController, params_for_model
from companion.sim.quadrotor import QuadrotorParams
from companion.sim.world import SimWorld

DT = 0.005  # 200 Hz: the world step costs ~1 ms here; the loops run at 400 Hz on ArduCopter


def _world(model: str, **fields: object) -> SimWorld:
    quad = QuadrotorParams()
    fc = SimWorld.default_fc_params(quad, None, **fields) if model == "ideal" else None
    world = SimWorld(quad=quad, fc_params=fc)
    if model != "ideal":
        base = SimWorld.default_fc_params(quad, None)
        p = params_for_model(model, mass_kg=base.mass_kg, inertia_kg_m2=base.inertia_kg_m2,
                             max_thrust_n=base.max_thrust_n, max_torque_nm=base.max_torque_nm, **fields)
        world.flight_controller = FlightController(world.platform_port, p)
    return world


def _airborne(world: SimWorld, height_m: float = 1.5) -> FlightController:
    fc = world.flight_controller
    if fc.params.model == "px4":
        for _ in range(int(1.2 / DT)):  # PX4: a setpoint stream for ~1 s before OFFBOARD
            fc.attitude_setpoint((0.0, 0.0, 0.0), thrust_n=0.0)
            world.step(DT)
    assert fc.arm()[0] == 0
    stay = fc.params.model == "ardupilot"
    if stay:
        assert fc.set_mode(FlightMode.OFFBOARD)[0] == 0
    assert fc.takeoff(height_m, stay_in_mode=stay)[0] == 0
    world.run_for(3.0 + height_m / fc.params.takeoff_speed_m_s, DT)
    assert world.plant.position_m[2] == pytest.approx(height_m, abs=0.15)
    return fc


def _pitch_step_time(loop: AttitudeLoop, step_rad: float = 0.1, dt: float = 0.0025) -> float:
    """Time [s] for the pitch of a rigid body (J = 0.032 kg m^2 per axis, small angles) to
    reach 63 % of a step of the attitude setpoint under ``loop``."""
    j = 0.032
    att = [0.0, 0.0, 0.0]
    rate = [0.0, 0.0, 0.0]
    loop.reset(att)
    t = 0.0
    while t < 1.5:
        tau = loop.torque(dt, (0.0, step_rad, 0.0), att, rate)
        for i in range(3):
            rate[i] += tau[i] / j * dt
            att[i] += rate[i] * dt
        t += dt
        if att[1] >= 0.632 * step_rad:
            return t
    return math.inf


def test_sqrt_controller_is_linear_near_zero_and_square_root_beyond() -> None:
    assert sqrt_controller(0.01, 4.5, 19.2, 0.0) == pytest.approx(0.045)
    big = sqrt_controller(1.0, 4.5, 19.2, 0.0)
    linear = 19.2 / 4.5**2
    assert big == pytest.approx(math.sqrt(2 * 19.2 * (1.0 - linear / 2)))
    assert big < 4.5  # the acceleration limit bounds the approach rate
    assert sqrt_controller(0.001, 1000.0, 0.0, 0.002) == pytest.approx(0.5)  # no overshoot in one step


LIMITS = (2.0, 2.0, 1.0)


@pytest.mark.parametrize("tc", [0.05, 0.15, 0.3])
def test_arducopter_pitch_lags_by_its_input_time_constant(tc: float) -> None:
    """ArduCopter's attitude response is dominated by ATC_INPUT_TC (issue 11 measured a
    ~156 ms lag on SITL with the stock 0.15 s) plus ~1 / ATC_ANG_PIT_P of angle loop."""
    params = apply_parameters("ardupilot", {"ATC_INPUT_TC": tc})
    assert isinstance(params, ArduCopterParams)
    t = _pitch_step_time(ArduCopterAttitude(params, LIMITS))
    assert tc <= t <= tc + 0.1


@pytest.mark.parametrize(("p", "low", "high"), [(6.5, 0.12, 0.25), (4.0, 0.2, 0.35)])
def test_px4_pitch_response_follows_mc_pitch_p(p: float, low: float, high: float) -> None:
    """PX4: rate setpoint = MC_PITCH_P x angle error: time constant ~ 1 / P plus the rate loop."""
    params = apply_parameters("px4", {"MC_PITCH_P": p})
    assert isinstance(params, Px4Params)
    assert low <= _pitch_step_time(Px4Attitude(params, LIMITS)) <= high


@pytest.mark.slow
def test_arducopter_guided_timeout_levels_and_holds_altitude() -> None:
    world = _world("ardupilot")
    fc = _airborne(world)
    weight = fc.params.mass_kg * 9.8
    for _ in range(int(0.5 / DT)):
        fc.attitude_setpoint((0.0, 0.15, 0.0), thrust_n=weight)
        world.step(DT)
    world.run_for(2.5, DT)  # GUID_TIMEOUT 3 s: still flying the last setpoint
    assert float(world.plant.attitude_rad[1]) > 0.1
    world.run_for(0.6, DT)
    z_timeout = float(world.plant.position_m[2])
    world.run_for(2.0, DT)
    assert abs(float(world.plant.attitude_rad[1])) < 0.03
    assert fc.mode is FcMode.OFFBOARD  # GUIDED stays GUIDED
    assert abs(float(world.plant.position_m[2]) - z_timeout) < 0.3
    assert any("timeout" in text for *_, text in world.status_texts)


def test_arducopter_loiter_without_rc_descends_and_brake_holds() -> None:
    world = _world("ardupilot")
    fc = _airborne(world, 3.0)
    fc.enter_mode(FcMode.LOITER)
    world.run_for(1.5, DT)
    assert float(world.plant.velocity_m_s[2]) < -2.0  # PILOT_SPEED_DN (250 cm/s) with the stick at the bottom
    fc.enter_mode(FcMode.BRAKE)
    world.run_for(3.0, DT)
    z = float(world.plant.position_m[2])
    world.run_for(3.0, DT)
    assert abs(float(world.plant.position_m[2]) - z) < 0.05
    assert fc.mode.flight_mode is FlightMode.HOLD
    # the app's HOLD is BRAKE on this model, never the stick-dependent LOITER
    fc.set_mode(FlightMode.HOLD)
    assert fc.mode is FcMode.BRAKE


@pytest.mark.slow
def test_arducopter_land_speed_and_disarm() -> None:
    world = _world("ardupilot")
    fc = _airborne(world, 2.0)
    fc.land()
    world.run_for(2.0, DT)
    assert float(world.plant.velocity_m_s[2]) == pytest.approx(-0.5, abs=0.1)  # LAND_SPEED 50 cm/s
    world.run_for(6.0, DT)
    assert not fc.armed


def test_arducopter_refuses_to_arm_before_the_ekf_origin() -> None:
    world = _world("ardupilot", ekf_origin_delay_s=2.0)
    fc = world.flight_controller
    result, text = fc.arm()
    assert result != 0 and "Position Estimate" in text
    world.run_for(2.1, DT)
    assert fc.arm()[0] == 0


@pytest.mark.slow
def test_px4_offboard_needs_a_second_of_stream_and_loss_returns() -> None:
    world = _world("px4")
    fc = world.flight_controller
    for _ in range(int(0.3 / DT)):
        fc.attitude_setpoint((0.0, 0.0, 0.0), thrust_n=0.0)
        world.step(DT)
    assert fc.set_mode(FlightMode.OFFBOARD)[0] != 0  # 0.3 s of stream: refused
    fc = _airborne(world)
    weight = fc.params.mass_kg * 9.8
    for _ in range(int(1.2 / DT)):
        fc.attitude_setpoint((0.0, 0.0, 0.0), thrust_n=weight)
        world.step(DT)
    assert fc.set_mode(FlightMode.OFFBOARD)[0] == 0
    world.run_for(0.9, DT)
    assert fc.mode is FcMode.OFFBOARD  # COM_OF_LOSS_T 1 s not yet
    world.run_for(0.3, DT)
    # COM_OBL_RC_ACT 0 without RC: Return (home is below: it lands at once)
    assert fc.mode in (FcMode.RETURN, FcMode.LAND)
    assert any("Offboard lost: RETURN" in text for *_, text in world.status_texts)


def test_parameters_by_real_name() -> None:
    p = apply_parameters("ardupilot", {"ATC_INPUT_TC": 0.2, "ATC_ANG_PIT_P": 6.0, "ANGLE_MAX": 2000})
    assert isinstance(p, ArduCopterParams)
    assert p.input_tc_s == 0.2 and p.angle_p == (4.5, 6.0, 4.5)
    assert p.angle_max_rad == pytest.approx(math.radians(20.0))
    assert "MC_ROLL_P" in parameter_names("px4") and "MC_ROLL_P" not in parameter_names("ardupilot")
    with pytest.raises(ValueError, match="MC_ROLL_P"):
        apply_parameters("ardupilot", {"MC_ROLL_P": 4.0})


def test_wind_force_and_gusts() -> None:
    calm = Wind((3.0, 0.0, 0.0), 0.0)
    f = calm.force(0.0, (0.0, 0.0, 0.0))
    assert f[0] == pytest.approx(0.06 * 9.0) and abs(f[1]) < 1e-12
    assert calm.force(0.0, (3.0, 0.0, 0.0))[0] == pytest.approx(0.0)  # moving with the air
    gusty = Wind((0.0, 0.0, 0.0), 1.0, seed=3)
    ts = np.arange(0.0, 600.0, 0.05)
    w = np.array([gusty.air_velocity(float(t)) for t in ts])
    rms = np.sqrt(np.mean(w**2, axis=0))
    assert rms[0] == pytest.approx(1.0, rel=0.25) and rms[2] == pytest.approx(0.5, rel=0.25)
    # Dryden-like: most of the energy below 1 / (2 pi T) ~ 0.1 Hz... well below 1 Hz
    spec = np.abs(np.fft.rfft(w[:, 0])) ** 2
    freqs = np.fft.rfftfreq(len(ts), 0.05)
    assert spec[freqs < 0.5].sum() > 0.8 * spec.sum()


@pytest.mark.slow
def test_wind_pushes_the_vehicle_in_the_world() -> None:
    quad = QuadrotorParams()
    world = SimWorld(quad=quad, wind=Wind((3.0, 0.0, 0.0)))
    fc = _airborne(world)
    for _ in range(int(0.2 / DT)):
        fc.attitude_setpoint((0.0, 0.0, 0.0), thrust_n=fc.params.mass_kg * 9.8)
        world.step(DT)
    assert fc.set_mode(FlightMode.OFFBOARD)[0] == 0
    x0 = float(world.plant.position_m[0])
    for _ in range(int(1.0 / DT)):  # offboard, level: nothing resists the wind
        fc.attitude_setpoint((0.0, 0.0, 0.0), thrust_n=fc.params.mass_kg * 9.8)
        world.step(DT)
    assert float(world.plant.position_m[0]) - x0 > 0.05


def test_xy_margin_behind_an_attitude_lag() -> None:
    """The shipped free-flight x/y gains (20 /s) cannot follow a 0.15 s attitude response;
    config/autopilot-attitude.yaml's (2.5 /s) can, up to 0.3 s."""
    fast = axis_slopes(SurfaceGains(10.5, 0.5, 0.6, 0.001),
                       ReachingGains(2.5, 0.5, 0.6, 1.6667, 0.05, 0.2, 0.02))
    gentle = axis_slopes(SurfaceGains(1.3125, 0.0625, 0.6, 0.001),
                         ReachingGains(0.3125, 0.0625, 0.6, 1.6667, 0.05, 0.025, 0.02))
    assert fast[0] == pytest.approx(20.0, rel=0.02) and fast[1] == pytest.approx(20.0, rel=0.02)
    assert gentle[0] == pytest.approx(2.5, rel=0.02) and gentle[1] == pytest.approx(2.5, rel=0.02)
    assert attitude_lag_margin(*fast, 0.15) < 1.0
    assert attitude_lag_margin(*gentle, 0.3) > 2.0
