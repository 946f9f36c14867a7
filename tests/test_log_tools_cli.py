"""`companion plot` and `companion log export`: labelled figures; bad paths and files in one line."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from companion.cli import main
from companion.flightlog.recorder import Recorder
from companion.flightlog.tools import field_unit, plot_log


def _app_like_log(path: Path) -> None:
    """The app's topics (companion/runtime/app.py channels), a short made-up flight."""
    ticks = iter(range(10**6))  # a clock 1 s further at every call: a chunk per drain
    with Recorder(path, clock=lambda: float(next(ticks))) as rec:
        arm = rec.channel("/arm", ["q1", "q2", "q3", "force_n", "force_sp_n"])
        plat = rec.channel("/platform", ["x", "x_sp", "roll", "roll_sp", "thrust_n"])
        timing = rec.channel(
            "/timing", {"loop": str, "lateness_us": float, "exec_us": float, "overruns": int}
        )
        rec.event(0.0, "phase", "0: preflight started")
        rec.event(1.0, "phase", "1: contact started")
        rec.event(2.5, "fault_injected", "force_stale")
        for i in range(300):
            t = i * 0.01
            f = 5.0 * min(1.0, max(0.0, t - 1.0))
            arm.append(t, 0.1, 0.2, 0.3, f + 0.05 * math.sin(30 * t), f)
            plat.append(t, 0.01 * t, 0.0, 0.001 * math.sin(t), 0.0, 20.0)
            for name in ("arm", "platform", "physics"):
                timing.append(t, name, 10.0 + i % 7, 50.0, 0)
            if i % 50 == 49:
                rec.drain()


def test_units_come_from_the_field_names() -> None:
    assert field_unit("x_sp") == "m" and field_unit("roll") == "rad" and field_unit("force_sp_n") == "N"
    assert field_unit("lateness_us") == "µs" and field_unit("tau2") == "N m" and field_unit("mode") == ""


def test_an_app_log_gives_a_timing_panel_per_loop_and_a_force_figure(tmp_path: Path) -> None:
    log = tmp_path / "flight.mcap"
    _app_like_log(log)
    paths = {p.name for p in plot_log(log, tmp_path / "fig", mission="paper")}
    assert {"arm.png", "platform.png", "timing.png", "force.png"} <= paths
    import matplotlib.image as mpimg

    timing = mpimg.imread(tmp_path / "fig" / "timing.png")
    arm = mpimg.imread(tmp_path / "fig" / "force.png")
    assert timing.shape[0] > arm.shape[0]  # three loop panels stacked: a taller figure
    # the mission's force limit is drawn (the paper mission's contact max_force_n)
    from companion.flightlog.tools import _mission_limits

    limits = _mission_limits(log, "paper")
    assert list(limits) == ["mission max_force_n"] and 5.0 < limits["mission max_force_n"] <= 50.0


@pytest.mark.parametrize("command", [["plot"], ["log", "export", "--csv"]])
@pytest.mark.parametrize(
    ("make", "fragment"),
    [
        (lambda d: d / "nosuch.mcap", "no such file"),
        (lambda d: d, "not a regular file"),
        (lambda d: _write(d / "junk.mcap", b"\x00\x01junk" * 100), "not an MCAP file"),
        (lambda d: _write(d / "empty.mcap", b""), "no records"),
        (lambda d: _write(d / "text.mcap", b"hello"), "not an MCAP file"),
        (lambda d: _truncated(d, 40), "no records"),
    ],
)
def test_a_bad_log_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: list[str], make, fragment: str
) -> None:
    path = make(tmp_path)
    assert main([*command[:2], str(path), *command[2:], "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and fragment in err[0], err
    assert not (tmp_path / "o").exists()  # nothing written


@pytest.mark.parametrize("command", [["plot"], ["log", "export", "--csv"]])
def test_out_inside_a_file_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: list[str]
) -> None:
    log = tmp_path / "flight.mcap"
    _app_like_log(log)
    a_file = _write(tmp_path / "a-file", b"x")
    for out in (a_file, a_file / "inside"):
        assert main([*command[:2], str(log), *command[2:], "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and str(out) in err[0] and "file, not a folder" in err[0], err


def test_a_truncated_log_still_plots_what_it_holds(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _truncated(tmp_path, None)
    assert main(["plot", str(path), "--out", str(tmp_path / "fig")]) == 0
    assert "wrote" in capsys.readouterr().out and any((tmp_path / "fig").glob("*.png"))


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _truncated(d: Path, keep: int | None) -> Path:
    """A log cut after ``keep`` bytes (None: after two thirds, records left)."""
    full = d / "full.mcap"
    _app_like_log(full)
    data = full.read_bytes()
    cut = d / "cut.mcap"
    cut.write_bytes(data[: keep if keep is not None else 2 * len(data) // 3])
    full.unlink()
    return cut
