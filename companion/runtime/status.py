"""What a person sees while the app runs: the live status line and the event lines.

The status line is printed at ``app.status_rate_hz``. On a terminal it is rewritten in
place and never wider than :data:`WIDTH` columns; its fields carry their names and units,
and a field shows only where it applies (the position error while the companion flies the
platform, the force while pressing, overruns once there are any). Event lines (phases,
faults, reactions) clear the status line and print on their own line, so no tail of it
is left behind. On anything that is not a terminal (a pipe, the journal) the status is a
plain line once a second.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TextIO

from companion.mission.runner import ArmMode, Observations, Setpoints
from companion.runtime.scheduler import LoopTiming

WIDTH = 79  # columns: fits an 80-column terminal without wrapping
CLEAR_LINE = "\r\x1b[K"  # to the start of the line, then erase it
TIME_EPS_S = 1e-6


def _is_tty(stream: Any) -> bool:
    return bool(getattr(stream, "isatty", lambda: False)())


class StatusLine:
    """The live status: time, phase, position error, force against its setpoint, arm loop timing."""

    def __init__(self, setpoints: Setpoints, obs: Observations, now: Callable[[], float], rate_hz: float,
                 timings: Callable[[], list[LoopTiming]], stream: TextIO | Any, enabled: bool) -> None:
        self.setpoints = setpoints
        self.obs = obs
        self.now = now
        self.period_s = 1.0 / rate_hz
        self.timings = timings
        self.stream = stream
        self.enabled = enabled
        self.tty = _is_tty(stream)
        self._next = 0.0
        self._shown = False  # a status line is on the screen (terminal only)
        self._last_second = 0  # not a terminal: the whole second of the last line printed

    def event(self, t: float, kind: str, text: str) -> None:
        if not self.enabled:
            return
        line = f"[{t:8.2f} s] {kind}: {text}"
        if self.tty:
            print(CLEAR_LINE + line, file=self.stream, flush=True)
            self._shown = False
        else:
            print(line, file=self.stream)

    def text(self, t: float) -> str:
        """The status at ``t`` [s] in at most :data:`WIDTH` characters."""
        sp = self.setpoints
        obs = self.obs
        fields = [f"t {t:7.2f} s", sp.phase]
        if sp.platform_active and sp.platform_path is not None and not math.isnan(obs.position_m[0]):
            err = math.dist(sp.platform_reference(t)[0], obs.position_m)
            fields.append(f"pos err {err * 1e3:6.1f} mm")
        if sp.arm_mode is ArmMode.CONTACT:
            fields.append(f"force {obs.force_n:6.3f} N (set {sp.desired_force(t)[0]:5.2f})")
        for x in self.timings():
            if x.name == "arm":
                fields.append(f"arm late p99 {x.lateness_p99_us:4.0f} us")
                if x.overruns:
                    fields.append(f"overruns {x.overruns}")
        line = " | ".join(fields)
        return line if len(line) <= WIDTH else line[: WIDTH - 1] + "…"

    def tick(self, _deadline: float) -> None:
        t = self.now()
        # the clock's time is a sum of steps: allow for its rounding at the period's edge
        if not self.enabled or t < self._next - TIME_EPS_S:
            return
        self._next = t + self.period_s
        if self.tty:
            print(CLEAR_LINE + self.text(t), end="", file=self.stream, flush=True)
            self._shown = True
        elif math.floor(t + TIME_EPS_S) > self._last_second:
            self._last_second = math.floor(t + TIME_EPS_S)
            print(self.text(t), file=self.stream)

    def close(self) -> None:
        """End the status line (terminal only), so what follows starts on a fresh line."""
        if self.enabled and self.tty and self._shown:
            print(CLEAR_LINE, end="", file=self.stream, flush=True)
            self._shown = False
