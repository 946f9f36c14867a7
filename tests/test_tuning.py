"""companion tune: the space and conditions files, an SQLite study end to end, bad input.

The trials fly the real arm scenario (paper-arm, shortened to 0.6 s by --set) against the
simulated plant; nothing is mocked.
"""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest

optuna = pytest.importorskip("optuna", reason="the tune extra is not installed")

from companion.cli import main  # noqa: E402
from companion.profiles.profile import ProfileError, load_study_profile  # noqa: E402
from companion.tuning.conditions import load_conditions, parse_seeds  # noqa: E402
from companion.tuning.space import load_space  # noqa: E402
from companion.tuning.targets import resolve_target  # noqa: E402
from companion.tuning.tune import _dominated, aggregate  # noqa: E402

# paper-arm in 0.6 s: approach to 0.2 s, force ramp to 0.4 s, hold to 0.6 s
SHORT = [
    "scenario.duration_s=0.6",
    "scenario.approach.end_s=0.2",
    "scenario.contact.ramp_start_s=0.2",
    "scenario.contact.ramp_end_s=0.4",
    "scenario.contact.hold_end_s=0.6",
]
SET = [a for kv in SHORT for a in ("--set", kv)]

SPACE = """
parameters:
  arm.impedance.damping_n_s_m: {low: 100.0, high: 1500.0, log: true}
  arm.task_x.reaching.alpha2: {low: 2.0, high: 30.0}
"""
CONDITIONS = """
seeds: [1]
conditions:
  - {name: nominal}
  - {name: soft, plant.wall_stiffness_n_m: 5000.0}
"""


def _write(tmp: Path, name: str, text: str) -> Path:
    path = tmp / name
    path.write_text(text)
    return path


def _one_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.fixture
def target():
    return resolve_target("paper-arm", overrides=SHORT)


# ---------------------------------------------------------------- files
@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            "parameters:\n  arm.impedance.dampng_n_s_m: {low: 1.0, high: 2.0}\n",
            "parameters.arm.impedance.dampng_n_s_m: no such profile key",
        ),
        (
            "parameters:\n  arm.impedance.damping_n_s_m: {low: 5.0, high: 5.0}\n",
            "parameters.arm.impedance.damping_n_s_m: empty range",
        ),
        (
            "parameters:\n  arm.impedance.damping_n_s_m: {low: 0.0, high: 5.0, log: true}\n",
            "parameters.arm.impedance.damping_n_s_m.low: a log range needs low > 0",
        ),
        (
            "parameters:\n  arm.impedance.damping_n_s_m: {low: -5.0, high: 5.0}\n",
            "parameters.arm.impedance.damping_n_s_m.low: arm.impedance.damping_n_s_m: Input should be greater"
        ),
        (
            "parameters:\n  arm.joint1.surface.mu1: {low: 1.5, high: 3}\n",
            "parameters.arm.joint1.surface.mu1.low: an integer field",
        ),
        (
            "parameters:\n  arm.impedance.damping_n_s_m: {low: 1.0, high: 5.0, scale: log}\n",
            "parameters.arm.impedance.damping_n_s_m.scale: unknown field",
        ),
        ("parameters: {}\n", "parameters: a mapping of at least one"),
    ],
)
def test_a_bad_space_is_refused_with_the_field(tmp_path, target, text, expected):
    with pytest.raises(ProfileError) as err:
        load_space(_write(tmp_path, "space.yaml", text), target)
    assert len(err.value.problems) == 1
    assert expected in err.value.problems[0]


def test_space_kinds_follow_the_schema(tmp_path, target):
    space = load_space(
        _write(
            tmp_path,
            "space.yaml",
            """
parameters:
  arm.impedance.damping_n_s_m: {low: 100.0, high: 1500.0, log: true}
  arm.joint1.surface.mu1: {low: 1, high: 3, step: 2}
  scenario.controller: {choices: [rbfnn, ngftsmc]}
""",
        ),
        target,
    )
    kinds = {p.key: p.kind for p in space.parameters}
    assert kinds == {
        "arm.impedance.damping_n_s_m": "float",
        "arm.joint1.surface.mu1": "int",
        "scenario.controller": "categorical",
    }
    with pytest.raises(ProfileError, match=r"choices.1: scenario.controller"):
        load_space(
            _write(tmp_path, "bad.yaml", "parameters:\n  scenario.controller: {choices: [rbfnn, pid]}\n"),
            target,
        )


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            "conditions:\n  - {plant.wall_stifness_n_m: 5000.0}\n",
            "conditions.0.plant.wall_stifness_n_m: no such profile key",
        ),
        (
            "conditions:\n  - {name: neg, plant.wall_stiffness_n_m: -5.0}\n",
            "condition neg: plant.wall_stiffness_n_m: Input should be greater than or equal to 100",
        ),
        ("seeds: 5-2\n", "seeds: empty range 5-2"),
        ("conditions:\n  - {scenario.seed: 3}\n", "the seed is set by seeds:"),
        ("grid:\n  plant.tool_mass_kg: []\n", "grid.plant.tool_mass_kg: a non-empty list"),
        ("wind: 3\n", "wind: unknown field"),
    ],
)
def test_bad_conditions_are_refused_with_the_field(tmp_path, target, text, expected):
    with pytest.raises(ProfileError) as err:
        load_conditions(_write(tmp_path, "cond.yaml", text), target)
    assert len(err.value.problems) == 1
    assert expected in err.value.problems[0]


def test_conditions_product_and_seeds(tmp_path, target):
    cond = load_conditions(
        _write(
            tmp_path,
            "cond.yaml",
            """
seeds: 1-3
conditions:
  - {name: a}
  - {name: b, plant.tool_mass_kg: 0.1}
grid:
  plant.wall_stiffness_n_m: [1000.0, 20000.0]
""",
        ),
        target,
    )
    assert [c.name for c in cond.conditions] == [
        "a:wall_stiffness_n_m=1000.0",
        "a:wall_stiffness_n_m=20000.0",
        "b:wall_stiffness_n_m=1000.0",
        "b:wall_stiffness_n_m=20000.0",
    ]
    runs = cond.runs
    assert len(runs) == 12
    assert runs[-1].values == {
        "plant.tool_mass_kg": 0.1,
        "plant.wall_stiffness_n_m": 20000.0,
        "scenario.seed": 3,
    }
    assert parse_seeds("1,4-6", "--seeds") == (1, 4, 5, 6)
    assert load_conditions(None, target).runs[0].values == {"scenario.seed": 1}  # the profile's own seed


def test_aggregate_and_dominance():
    runs = [{"a": 1.0, "b": 4.0}, {"a": 3.0, "b": 2.0}]
    assert aggregate(runs, ["a", "b"], "worst") == [3.0, 4.0]
    assert aggregate(runs, ["a", "b"], "mean") == [2.0, 3.0]
    assert _dominated([3.0, 4.0], [[2.0, 4.0]])
    assert not _dominated([3.0, 4.0], [[2.0, 5.0], [3.0, 4.0]])  # equal is not dominated


# ---------------------------------------------------------------- the command
def test_tune_sqlite_end_to_end(tmp_path, capsys):
    space = _write(tmp_path, "space.yaml", SPACE)
    cond = _write(tmp_path, "cond.yaml", CONDITIONS)
    out = tmp_path / "run"
    args = [
        "tune",
        "paper-arm",
        "--trials",
        "3",
        "--space",
        str(space),
        "--conditions",
        str(cond),
        "--out",
        str(out),
        "--seed",
        "3",
        "--startup-trials",
        "2",
        "--quiet",
        *SET,
    ]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "best: trial" in printed
    study = optuna.load_study(study_name="paper-arm", storage=f"sqlite:///{out / 'study.db'}")
    trials = study.get_trials()
    finished = [t for t in trials if t.state.name in ("COMPLETE", "PRUNED")]
    assert len(finished) >= 3
    assert not [t for t in trials if t.state.name == "RUNNING"]
    for t in trials:
        if t.state.name == "COMPLETE":
            runs = t.user_attrs["runs"]
            assert [r["run"] for r in runs] == ["nominal/seed1", "soft/seed1"]
            # the score is the worst run, per objective
            assert t.values == [max(r["force_error_n"] for r in runs), max(r["torque_step_nm"] for r in runs)]
            assert all(r["force_error_n"] < 5.0 for r in runs)  # real runs, not the penalty
    summary = json.loads((out / "summary.json").read_text())
    best = study.trials[summary["best_trial"]]
    assert summary["best_params"] == best.params
    assert summary["best_trial"] in summary["pareto_trials"]
    for name in ("report.md", "history.png", "pareto.png", "best.yaml"):
        assert (out / name).stat().st_size > 0
    # the overlay loads with include: after the profile it tunes
    from companion.profiles.profile import SCENARIO_DIR

    scenario = _write(
        tmp_path, "tuned.yaml", f"include: [{SCENARIO_DIR / 'paper-arm.yaml'}, {out / 'best.yaml'}]\n"
    )
    tuned = load_study_profile(str(scenario))
    assert tuned.arm.impedance.damping_n_s_m == pytest.approx(best.params["arm.impedance.damping_n_s_m"])
    assert tuned.arm.task_x.reaching.alpha2 == pytest.approx(best.params["arm.task_x.reaching.alpha2"])
    # the same command with more trials carries on with the same study
    assert main([*args[:2], "--trials", "4", *args[4:]]) == 0
    capsys.readouterr()
    study = optuna.load_study(study_name="paper-arm", storage=f"sqlite:///{out / 'study.db'}")
    assert len([t for t in study.get_trials() if t.state.name in ("COMPLETE", "PRUNED")]) >= 4
    # and another space on that study is refused: one line, the study untouched
    other = _write(
        tmp_path, "other.yaml", "parameters:\n  arm.impedance.stiffness_n_m: {low: 100.0, high: 5000.0}\n"
    )
    before = len(study.get_trials())
    assert main([*args[:4], "--space", str(other), *args[6:]]) == 2
    assert "made with another space" in _one_error(capsys)
    assert (
        len(optuna.load_study(study_name="paper-arm", storage=f"sqlite:///{out / 'study.db'}").get_trials())
        == before
    )


def test_bad_space_writes_nothing(tmp_path, capsys):
    space = _write(tmp_path, "space.yaml", "parameters:\n  arm.impedance.nope: {low: 1.0, high: 2.0}\n")
    out = tmp_path / "run"
    assert main(["tune", "paper-arm", "--trials", "2", "--space", str(space), "--out", str(out)]) == 2
    line = _one_error(capsys)
    assert "parameters.arm.impedance.nope: no such profile key" in line
    assert not out.exists()


def test_bad_conditions_value_on_the_command(tmp_path, capsys):
    space = _write(tmp_path, "space.yaml", SPACE)
    cond = _write(tmp_path, "cond.yaml", "conditions:\n  - {name: w, plant.wall_stiffness_n_m: 0.0}\n")
    out = tmp_path / "run"
    rc = main(
        [
            "tune",
            "paper-arm",
            "--trials",
            "2",
            "--space",
            str(space),
            "--conditions",
            str(cond),
            "--out",
            str(out),
        ]
    )
    assert rc == 2
    assert "condition w: plant.wall_stiffness_n_m" in _one_error(capsys)
    assert not out.exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_unreachable_storage_is_one_line(tmp_path, capsys):
    space = _write(tmp_path, "space.yaml", SPACE)
    url = f"postgresql://postgres@127.0.0.1:{_free_port()}/tune"
    assert (
        main(
            [
                "tune",
                "paper-arm",
                "--trials",
                "2",
                "--space",
                str(space),
                "--storage",
                url,
                "--out",
                str(tmp_path / "run"),
            ]
        )
        == 2
    )
    line = _one_error(capsys)
    assert line.startswith("companion: error: --storage: cannot reach 'postgresql://postgres@127.0.0.1:")


def test_cmaes_takes_one_objective(tmp_path, capsys):
    space = _write(tmp_path, "space.yaml", SPACE)
    assert (
        main(
            [
                "tune",
                "paper-arm",
                "--trials",
                "2",
                "--space",
                str(space),
                "--sampler",
                "cmaes",
                "--out",
                str(tmp_path / "run"),
            ]
        )
        == 2
    )
    assert "--sampler cmaes: one objective only" in _one_error(capsys)
    assert (
        main(
            [
                "tune",
                "paper-arm",
                "--trials",
                "2",
                "--space",
                str(space),
                "--objectives",
                "position_error_m",
                "--out",
                str(tmp_path / "run"),
            ]
        )
        == 2
    )
    assert "'position_error_m' is not a metric of scenario:paper-arm" in _one_error(capsys)


@pytest.mark.slow
def test_tune_single_objective_cmaes_prunes(tmp_path, capsys):
    """One objective: intermediate values per run, the median pruner stops trials."""
    space = _write(tmp_path, "space.yaml", SPACE)
    cond = _write(tmp_path, "cond.yaml", "seeds: 1-3\n")
    out = tmp_path / "run"
    assert (
        main(
            [
                "tune",
                "paper-arm",
                "--trials",
                "10",
                "--space",
                str(space),
                "--conditions",
                str(cond),
                "--sampler",
                "cmaes",
                "--objectives",
                "force_error_n",
                "--startup-trials",
                "3",
                "--seed",
                "1",
                "--out",
                str(out),
                "--quiet",
                *SET,
            ]
        )
        == 0
    )
    capsys.readouterr()
    study = optuna.load_study(study_name="paper-arm", storage=f"sqlite:///{out / 'study.db'}")
    for t in study.get_trials():
        if t.state.name == "COMPLETE":
            assert sorted(t.intermediate_values) == [0, 1, 2]
            assert t.value == pytest.approx(max(r["force_error_n"] for r in t.user_attrs["runs"]))
        if t.state.name == "PRUNED":
            assert len(t.intermediate_values) < 3
