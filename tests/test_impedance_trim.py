"""The impedance loop's force trim (companion.control.impedance): at DC the paper's loop is
a proportional force loop, so a static tracking error of the inner loop stays a static
force error; the trim integrates it away."""

from __future__ import annotations

import pytest

from companion.control.impedance import ImpedanceOuterLoop, ImpedanceParams

DT = 0.001
WALL_X = 0.75  # m
K_WALL = 10_000.0  # N/m, the Table 1 k_t
TRACKING_ERROR = 3e-5  # m: the inner loop stops 0.03 mm short of its target
GAIN = 0.0033  # m/(N s), config/realistic.yaml


def _press(gain: float, seconds: float, force_n: float = 5.0) -> list[float]:
    """Force error [N] per step of the loop closed through the wall and an inner loop with a
    static tracking error (the force sensor reads the previous step's force)."""
    loop = ImpedanceOuterLoop(ImpedanceParams(force_trim_gain_m_n_s=gain), DT)
    loop.reset()
    force, errors = 0.0, []
    for _ in range(round(seconds / DT)):
        x_d, _, _ = loop.step(WALL_X, force_n, 0.0, force)
        force = K_WALL * max(0.0, x_d - TRACKING_ERROR - WALL_X)
        errors.append(force - force_n)
    return errors


def test_without_the_trim_a_tracking_error_stays_a_force_error() -> None:
    k_eq = 1.0 / (1.0 / 1000.0 + 1.0 / K_WALL)  # the loop's DC stiffness, 909 N/m
    assert _press(0.0, 8.0)[-1] == pytest.approx(-k_eq * TRACKING_ERROR, rel=0.01)


def test_the_trim_removes_it() -> None:
    static = abs(_press(0.0, 8.0)[-1])
    errors = _press(GAIN, 8.0)
    at = {t: abs(errors[round(t / DT) - 1]) for t in (0.1, 1.0, 2.0, 3.0, 5.0)}
    assert at[0.1] < 0.35 * static  # most of it within a tenth of a second
    assert at[5.0] < 0.001 * static
    # the rest decays without overshoot (one sign) at ~1.2 /s (module docstring)
    assert all(e < 0.0 for e in errors[200:5000])
    assert at[2.0] / at[1.0] == pytest.approx(0.30, abs=0.05)
    assert at[3.0] / at[2.0] == pytest.approx(0.30, abs=0.05)


def test_the_trim_is_bounded_and_reset_with_the_contact() -> None:
    loop = ImpedanceOuterLoop(ImpedanceParams(force_trim_gain_m_n_s=GAIN, max_force_trim_m=0.0002), DT)
    loop.reset()
    for _ in range(5000):  # a residual that never closes (0.4 N, inside the band)
        loop.step(WALL_X, 5.0, 0.0, 4.6)
    assert loop.force_trim_m == pytest.approx(0.0002)
    loop.reset()
    assert loop.force_trim_m == 0.0


def test_the_trim_holds_while_the_contact_is_lost() -> None:
    """Off the wall (5 N missing, outside the 0.5 N band) nothing winds up: when the tool
    comes back the trim has not pushed the target into the wall."""
    loop = ImpedanceOuterLoop(ImpedanceParams(force_trim_gain_m_n_s=GAIN), DT)
    loop.reset()
    for _ in range(3000):
        loop.step(WALL_X, 5.0, 0.0, 0.0)
    assert loop.force_trim_m == 0.0
