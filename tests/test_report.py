"""The validation tables rendered from result records (``porisph table``)."""

from porisph_jax import report


def _record(case, dtype, value, limit, passed):
    return {
        "case": case,
        "dx": 0.01,
        "dtype": dtype,
        "n_particles": 10,
        "steps": 5,
        "metrics": {"err": value, "drift": 0.0},
        "thresholds": {"err": limit},
        "checks": {"err": value <= limit},
        "passed": passed,
        "wall_s": 1.0,
        "compile_s": 2.0,
    }


def test_table_lists_metrics_with_thresholds_and_verdicts():
    text = report.table([_record("a", "float64", 0.004, 0.005, True)])
    assert "| a | 0.01 | float64 | 10 | 5 | err 0.004 / 0.005; drift 0 | pass | 1.0 | 2.0 |" in text


def test_precision_table_pairs_the_float_types_and_marks_a_differing_verdict():
    records = [
        _record("a", "float64", 0.004, 0.005, True),
        _record("a", "float32", 0.006, 0.005, False),
        _record("b", "float64", 0.001, 0.005, True),  # no float32 run: not listed
    ]
    text = report.precision_table(records)
    assert "| a | 0.01 | err | 0.004 | 0.006 | 0.002 | pass / FAIL **differs** |" in text
    assert "| a | 0.01 | **case verdict** |  |  |  | pass / FAIL **differs** |" in text
    assert "| b |" not in text


def test_summary_is_one_line_per_case_at_its_judged_d_with_the_metric_nearest_its_bound():
    fine = _record("a", "float64", 0.004, 0.005, True)
    fine["metrics"]["far"], fine["thresholds"]["far"], fine["checks"]["far"] = 0.1, 1.0, True
    coarse = dict(_record("a", "float64", 0.009, 0.005, False), dx=0.02)
    single = _record("a", "float32", 0.003, 0.005, True)  # float32: not the summary's line
    text = report.summary([coarse, fine, single], judged=lambda case: 0.01)
    rows = [line for line in text.splitlines() if line.startswith("| a |")]
    assert rows == ["| a |  | err | 0.004 | 0.005 | 0.01 | pass | 3 | pre-scheme |"]
    fine["scheme"] = "porisph"  # a record says the scheme it ran
    assert "| pass | 3 | porisph |" in report.summary([fine], judged=lambda case: 0.01)


def test_summary_takes_the_judged_d_from_the_case_config():
    assert report.judged_dx("caisson") == 0.01  # [validation] judged_dx, not scene.dx
    assert report.judged_dx("liu1999") == 0.005  # [validation] judged_dx
    assert report.judged_dx("hydrostatic") == 0.01  # scene.dx
    assert report.judged_dx("not_a_case") is None
