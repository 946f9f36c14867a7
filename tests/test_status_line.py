"""The live status line: 80 columns, labelled fields with units, only what applies, in place."""

from __future__ import annotations

import io
import itertools

from companion.control.trajectory import QuinticSegment
from companion.mission.phases import ForceProfile, HoldSegment, RampSegment
from companion.mission.runner import ArmMode, Observations, Setpoints
from companion.runtime.scheduler import LoopTiming
from companion.runtime.status import CLEAR_LINE, WIDTH, StatusLine


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _timing(overruns: int = 0) -> list[LoopTiming]:
    return [LoopTiming("arm", 1000.0, 100, overruns, 40.0, 97.0, 900.0, 30.0, 60.0, 80.0),
            LoopTiming("platform", 500.0, 50, 0, 40.0, 120.0, 800.0, 30.0, 60.0, 80.0)]


def _status(stream: io.StringIO, overruns: int = 0) -> tuple[StatusLine, Setpoints, Observations]:
    sp, obs = Setpoints(), Observations()
    clock = [0.0]
    line = StatusLine(sp, obs, lambda: clock[0], 5.0, lambda: _timing(overruns), stream, True)
    return line, sp, obs


def test_preflight_shows_no_position_error_and_no_force() -> None:
    line, sp, _ = _status(Terminal())
    sp.phase = "preflight"
    text = line.text(0.5)
    assert "nan" not in text and "pos err" not in text and "force" not in text
    assert text.startswith("t    0.50 s | preflight")
    assert "arm late p99   97 us" in text


def test_flying_shows_the_position_error_in_mm_and_landing_does_not() -> None:
    line, sp, obs = _status(Terminal())
    sp.phase, sp.platform_active = "goto", True
    sp.platform_path = QuinticSegment(0.0, 0.0, (1.0, 0.0, 1.5), (1.0, 0.0, 1.5))
    obs.position_m = (1.0, 0.003, 1.5 + 0.004)
    assert "pos err    5.0 mm" in line.text(3.0)
    sp.phase, sp.platform_active = "land", False  # the autopilot lands: no companion reference
    assert "pos err" not in line.text(40.0)


def test_contact_shows_the_force_against_its_setpoint() -> None:
    line, sp, obs = _status(Terminal())
    sp.phase, sp.arm_mode = "contact", ArmMode.CONTACT
    profile = ForceProfile([RampSegment(type="ramp", to_n=5.0, duration_s=1.0),
                            HoldSegment(type="hold", duration_s=5.0)])
    sp.contact.start(10.0, profile, 0.3, 0.01, 0.03)
    sp.contact.touched = True
    obs.force_n = 4.965
    assert "force  4.965 N (set  5.00)" in line.text(12.0)


def test_every_line_fits_80_columns_even_with_large_numbers() -> None:
    line, sp, obs = _status(Terminal(), overruns=123456)
    sp.phase, sp.arm_mode, sp.platform_active = "contact", ArmMode.CONTACT, True
    sp.platform_path = QuinticSegment(0.0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    obs.position_m = (1e4, 1e4, 1e4)
    obs.force_n = -12345.678
    for t in (0.0, 99999.99, 1e7):
        assert len(line.text(t)) <= WIDTH


def test_a_terminal_gets_the_line_in_place_and_events_on_their_own_lines() -> None:
    term = Terminal()
    line, sp, _ = _status(term)
    sp.phase = "takeoff"
    line.tick(0.0)
    line.event(0.1, "phase", "2: takeoff done")
    line.close()
    out = term.getvalue()
    assert out.startswith(CLEAR_LINE + "t    0.00 s | takeoff")
    assert CLEAR_LINE + "[    0.10 s] phase: 2: takeoff done\n" in out
    assert not any(part.endswith(" ") for part in out.split(CLEAR_LINE))  # no padding left behind


def test_a_pipe_gets_plain_lines_once_a_second() -> None:
    pipe = io.StringIO()
    sp, obs = Setpoints(), Observations()
    clock = [0.0]
    line = StatusLine(sp, obs, lambda: clock[0], 5.0, _timing, pipe, True)
    for k in range(51):  # 10 s at 5 Hz
        clock[0] = k * 0.2
        line.tick(clock[0])
    out = pipe.getvalue()
    assert "\r" not in out and "\x1b" not in out
    times = [float(x.split()[1]) for x in out.splitlines()]
    assert times == [float(s) for s in range(1, 11)]  # one line a second, not five
    assert all(0.8 < b - a < 1.2 for a, b in itertools.pairwise(times))
