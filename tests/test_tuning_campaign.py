"""companion campaign on a real local Dask cluster (scheduler + two worker processes):
the table, the JSON lines, resuming, an unreachable scheduler."""

from __future__ import annotations

import json
import socket

import pytest

pytest.importorskip("distributed", reason="the tune extra is not installed")
pytest.importorskip("optuna", reason="the tune extra is not installed")

from companion.cli import main
from companion.tuning.campaign import read_results

SHORT = [
    "scenario.duration_s=0.6",
    "scenario.approach.end_s=0.2",
    "scenario.contact.ramp_start_s=0.2",
    "scenario.contact.ramp_end_s=0.4",
    "scenario.contact.hold_end_s=0.6",
]
SET = [a for kv in SHORT for a in ("--set", kv)]
CONDITIONS = """
conditions:
  - {name: nominal}
  - {name: soft-wall, plant.wall_stiffness_n_m: 5000.0}
"""


@pytest.mark.slow  # two Dask worker processes flying a campaign twice
@pytest.mark.timeout(900)  # a real cluster of two processes on a shared two-core machine
def test_campaign_on_two_dask_workers_resumes(tmp_path, capsys):
    cond = tmp_path / "cond.yaml"
    cond.write_text(CONDITIONS)
    out = tmp_path / "camp"
    args = [
        "campaign",
        "paper-arm",
        "--conditions",
        str(cond),
        "--seeds",
        "1-2",
        "--workers",
        "2",
        "--out",
        str(out),
        "--quiet",
        *SET,
    ]
    assert main(args) == 0
    printed = capsys.readouterr().out
    records = read_results(out / "results.jsonl")
    assert sorted(r["run"] for r in records) == sorted(
        ["soft-wall/seed1", "soft-wall/seed2", "nominal/seed1", "nominal/seed2"]
    )
    assert len({r["worker_pid"] for r in records}) == 2  # both worker processes flew
    assert all(not r["failed"] and r["force_error_n"] < 1.0 for r in records)  # real runs, no penalty
    summary = json.loads((out / "summary.json").read_text())
    nominal = [r["force_error_n"] for r in records if r["condition"] == "nominal"]
    stats = summary["stats"]["conditions"]["nominal"]["force_error_n"]
    assert stats["worst"] == max(nominal)
    assert stats["mean"] == pytest.approx(sum(nominal) / 2)
    assert "ALL" in printed and "soft-wall" in printed
    for name in ("conditions.png", "distribution.png", "campaign.md"):
        assert (out / name).stat().st_size > 0
    # interrupted: one run missing, the last line cut short by a kill; more seeds asked for
    lines = (out / "results.jsonl").read_text().splitlines()
    kept = [ln for ln in lines if json.loads(ln)["run"] != "nominal/seed2"]
    (out / "results.jsonl").write_text("\n".join(kept) + "\n" + lines[0][:25])
    assert main([*args[:5], "1-3", *args[6:]]) == 0
    capsys.readouterr()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["flown_now"] == 3  # nominal/seed2 again, and the two seed-3 runs
    runs = sorted(r["run"] for r in read_results(out / "results.jsonl"))
    assert runs == sorted(
        [
            "soft-wall/seed1",
            "soft-wall/seed2",
            "soft-wall/seed3",
            "nominal/seed1",
            "nominal/seed2",
            "nominal/seed3",
        ]
    )
    # another campaign into the same folder is refused
    cond.write_text("conditions:\n  - {name: other, plant.tool_mass_kg: 0.1}\n")
    assert main(args) == 2
    assert "holds another campaign" in capsys.readouterr().err


def test_unreachable_scheduler_is_one_line(tmp_path, capsys):
    cond = tmp_path / "cond.yaml"
    cond.write_text(CONDITIONS)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc = main(
        [
            "campaign",
            "paper-arm",
            "--conditions",
            str(cond),
            "--scheduler",
            f"tcp://127.0.0.1:{port}",
            "--out",
            str(tmp_path / "camp"),
            *SET,
        ]
    )
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        f"companion: error: --scheduler: cannot reach 'tcp://127.0.0.1:{port}'"
    )


def test_campaign_needs_valid_conditions(tmp_path, capsys):
    cond = tmp_path / "cond.yaml"
    cond.write_text("conditions:\n  - {name: x, plant.tool_mass_kg: 9.0}\n")
    assert main(["campaign", "paper-arm", "--conditions", str(cond), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "condition x: plant.tool_mass_kg" in err[0]
    assert not (tmp_path / "c").exists()
