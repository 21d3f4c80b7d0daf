"""The command line (``porisph_jax.cli``): exit codes, the case list, the help text.

The validation runs are replaced by records of a known verdict (``cases.run_case``
monkeypatched): these tests check what the command line makes of them, not the cases.
"""

import json

import pytest

from porisph_jax import cases, cli
from porisph_jax.config import ConfigError


def _record(passed, dx=0.01, judged=0.01):
    checks = {} if passed is None else {"gauge_rms_case1": passed}
    return {
        "case": "caisson",
        "dx": dx,
        "judged_dx": judged,
        "n_particles": 10,
        "steps": 2,
        "wall_s": 1.0,
        "compile_s": 1.0,
        "metrics": {"gauge_rms_case1": 0.004},
        "checks": checks,
        "passed": passed,
    }


@pytest.mark.parametrize(
    "passed, code, verdict", [(True, 0, "PASSED"), (False, 1, "FAILED"), (None, 3, "NOT JUDGED")]
)
def test_validate_exits_0_on_pass_1_on_fail_3_when_not_judged(
    monkeypatch, capsys, tmp_path, passed, code, verdict
):
    seen = {}

    def run_case(name, dx=None, progress=True, dtype=None):
        seen.update(name=name, dx=dx)
        return _record(passed, dx=0.02 if passed is None else 0.01)

    monkeypatch.setattr(cases, "run_case", run_case)
    out = tmp_path / "rec.json"
    dx = ["--dx", "0.02"] if passed is None else []
    assert cli.main(["validate", "caisson", "--quiet", "--json", str(out), *dx]) == code
    text = capsys.readouterr().out
    assert f"porisph validate caisson: {verdict}" in text
    assert seen == {"name": "caisson", "dx": 0.02 if passed is None else None}
    assert json.loads(out.read_text())["passed"] is passed
    if passed is None:
        assert "judged at dx 0.01 only" in text


def test_validate_exits_2_on_bad_input(monkeypatch, capsys):
    with pytest.raises(SystemExit) as info:  # argparse: not a case
        cli.main(["validate", "no_such_case"])
    assert info.value.code == 2
    assert "invalid choice: 'no_such_case'" in capsys.readouterr().err

    def bad(name, dx=None, progress=True, dtype=None):
        raise ConfigError("case.toml", "scene.dx", "0 is not allowed: give dx > 0")

    monkeypatch.setattr(cases, "run_case", bad)
    assert cli.main(["validate", "hydrostatic", "--dx", "0"]) == 2
    assert "scene.dx" in capsys.readouterr().err


def test_validate_help_names_every_case(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["validate", "--help"])
    assert info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps the epilog
    for name in cases.CASES:
        assert name in text
    assert "NOT JUDGED, exit code 3" in text


def test_cases_lists_judged_d_dim_and_the_recorded_run_time(capsys, tmp_path):
    rec = {"case": "thin_wall_3d", "dx": 0.02, "dtype": "float64"}
    (tmp_path / "t.json").write_text(json.dumps({**rec, "wall_s": 1180.0, "compile_s": 20.0}))
    assert cli.main(["cases", "--results", str(tmp_path)]) == 0
    rows = {line.split()[0]: line.split()[1:] for line in capsys.readouterr().out.splitlines()}
    assert rows["thin_wall_3d"] == ["0.02", "3", "20", "min"]
    assert rows["caisson"] == ["0.01", "2", "no", "record"]
    assert rows["liu1999"][:2] == ["0.005", "2"]
    assert set(cases.CASES) <= set(rows)
