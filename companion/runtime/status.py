"""What a person sees while the app runs: the live status line and the event lines.

The status line is printed at ``app.status_rate_hz`` (in place on a terminal, one line a
second otherwise); events (phases, faults, reactions) as their own lines.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TextIO

from companion.mission.runner import MissionRunner
from companion.runtime.scheduler import LoopTiming


class StatusLine:
    """The live status: time, phase, position error, force against its setpoint, loop timing."""

    def __init__(self, runner: MissionRunner, now: Callable[[], float], rate_hz: float,
                 timings: Callable[[], list[LoopTiming]], stream: TextIO | Any, enabled: bool) -> None:
        self.runner = runner
        self.now = now
        self.period_s = 1.0 / rate_hz
        self.timings = timings
        self.stream = stream
        self.enabled = enabled
        self._next = 0.0

    def event(self, t: float, kind: str, text: str) -> None:
        if self.enabled:
            print(f"\r[{t:8.2f} s] {kind}: {text}".ljust(100), file=self.stream)

    def tick(self, _deadline: float) -> None:
        t = self.now()
        if not self.enabled or t < self._next:
            return
        self._next = t + self.period_s
        sp = self.runner.setpoints
        obs = self.runner.obs
        err = math.nan
        if sp.platform_path is not None and not math.isnan(obs.position_m[0]):
            err = math.dist(sp.platform_reference(t)[0], obs.position_m)
        force_sp = sp.desired_force(t)[0]
        timing = " ".join(
            f"{x.name} p99 {x.lateness_p99_us:.0f}us/{x.overruns}"
            for x in self.timings()
            if x.name in ("arm", "platform")
        )
        line = (
            f"t {t:7.2f} s  {sp.phase:10s} pos err {err * 1e3:7.2f} mm  force {obs.force_n:6.3f} / "
            f"{force_sp:6.3f} N  {timing}"
        )
        stream = self.stream
        if getattr(stream, "isatty", lambda: False)():
            print("\r" + line.ljust(110), end="", file=stream, flush=True)
        elif int(t) != int(t - self.period_s):
            print(line, file=stream)
