"""Validation tables from result records (``porisph table``): never typed by hand.

Reads every ``*.json`` record that ``porisph validate --json`` wrote into a results
folder and renders
- the summary, one line per case (:func:`summary`: reference, the judged metric nearest
  its bound, the bound, the judged d, the result, the run time), spliced into the README
  between the ``<!-- validation-table -->`` markers and heading ``docs/validation.md``;
- the full table, one line per record (case, d, particles, every metric with its
  threshold, verdict, wall and compile time), and float32 against float64, in
  ``docs/validation.md``.
"""

from __future__ import annotations

import json
from pathlib import Path

from porisph_jax import io

BEGIN, END = "<!-- validation-table:begin -->", "<!-- validation-table:end -->"


def load_records(folder: str | Path) -> list[dict]:
    records = []
    for path in sorted(Path(folder).glob("*.json")):
        rec = json.loads(path.read_text())
        if "case" in rec and "metrics" in rec:
            rec["_file"] = path.name
            records.append(rec)
    return sorted(records, key=lambda r: (r["case"], -r["dx"]))


def _fmt(v) -> str:
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def verdict(passed) -> str:
    return "not judged" if passed is None else ("pass" if passed else "FAIL")


def markdown(columns: list[str], rows: list[list]) -> str:
    """A Markdown table: header ``columns``, one line per row of cells."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


COLUMNS = ["case", "d [m]", "dtype", "particles", "steps", "metric (value / threshold)"]
COLUMNS += ["verdict", "wall [s]", "compile [s]", "median CG it"]


def table(records: list[dict]) -> str:
    rows = []
    for r in records:
        parts = []
        for k, v in r["metrics"].items():
            if not isinstance(v, float):
                continue
            thr = r.get("thresholds", {}).get(k)
            judged = k in r.get("checks", {})
            parts.append(
                f"{k} {_fmt(v)}"
                + (f" / {_fmt(thr)}" if thr is not None else "")
                + ("" if judged or thr is None else " (not judged)")
            )
        cg = r.get("solver", {}).get("cg_iters_median", "")
        rows.append(
            [r["case"], r["dx"], r.get("dtype", ""), r["n_particles"], r["steps"]]
            + ["; ".join(parts), verdict(r["passed"]), f"{r['wall_s']:.1f}"]
            + [f"{r['compile_s']:.1f}", _fmt(cg)]
        )
    return markdown(COLUMNS, rows)


# what each case is compared with
REFERENCES = {
    "caisson": "steady Darcy-Forchheimer solver on the same section (seepage)",
    "caisson_case1": "steady Darcy-Forchheimer solver on the same section (seepage)",
    "caisson3d": "steady solver on the x-z section, the 2D SPH at the same d, uniform across y",
    "dam_break": "Koshizuka & Oka (1996) surge front",
    "forchheimer_column": "Forchheimer ODE of a falling column",
    "hydrostatic": "hydrostatic pressure",
    "hydrostatic_3d": "hydrostatic pressure (3D)",
    "liu1999": "Liu et al. (1999) measured surface profiles",
    "porous_block_at_rest": "hydrostatic head through a porous block",
    "porous_column": "hydrostatic head after draining into a porous layer",
    "robustness": "stiff and extreme variants complete, conserve volume",
    "sheet_pile_column": "hydrostatic head beside a sheet pile in a porous layer",
    "thin_wall_3d": "volume conservation on each side of a thin wall (3D)",
    "thin_wall_gap": "one common level through a gap under a thin wall",
    "thin_wall_partition": "volume conservation and hydrostatics beside a thin wall",
    "water_clock": "thesis arrival times, volume left above a porous layer",
}

SUMMARY_COLUMNS = ["case", "reference", "metric (nearest its bound)", "value", "bound"]
SUMMARY_COLUMNS += ["judged d [m]", "result", "run time [s]", "scheme"]
PRE_SCHEME = "pre-scheme"  # a record made before numerics.scheme, on a per-case recipe


def judged_dx(case: str) -> float | None:
    """The d a case is judged at (``cases.judged_dx``); None for a record of no bundled
    case."""
    from porisph_jax import cases

    return cases.judged_dx(case) if case in cases.CASES else None


def _nearest_bound(record: dict) -> tuple[str, float, float] | None:
    """The judged metric with the largest value / bound: (name, value, bound)."""
    judged = [
        (k, record["metrics"][k], record["thresholds"][k])
        for k in record.get("checks", {})
        if isinstance(record["metrics"].get(k), (int, float)) and k in record["thresholds"]
    ]
    if not judged:
        return None

    def load(item):
        _, value, bound = item
        return abs(value) / bound if bound else (0.0 if value == 0 else float("inf"))

    return max(judged, key=load)


def summary(records: list[dict], judged=judged_dx) -> str:
    """One line per case: its float64 record at the judged d (``judged(case)``), the
    judged metric nearest its bound, the result, the run time (``cases.record_seconds``)
    and the scheme it ran (:data:`PRE_SCHEME` for a record older than the scheme)."""
    from porisph_jax import cases

    rows = []
    for case in sorted({r["case"] for r in records}):
        d = judged(case)
        mine = [r for r in records if r["case"] == case and r.get("dtype", "float64") == "float64"]
        at = [r for r in mine if d is not None and abs(r["dx"] - d) <= 1e-9 * d]
        if not at:
            continue
        r = at[0]
        near = _nearest_bound(r)
        name, value, bound = near if near else ("", "", "")
        rows.append(
            [case, REFERENCES.get(case, ""), name, _fmt(value), _fmt(bound), r["dx"]]
            + [verdict(r["passed"]), f"{cases.record_seconds(r):.0f}"]
            + [r.get("scheme", PRE_SCHEME)]
        )
    return markdown(SUMMARY_COLUMNS, rows)


PRECISION_COLUMNS = ["case", "d [m]", "check", "float64", "float32", "difference"]
PRECISION_COLUMNS += ["verdict float64 / float32"]


def precision_table(records: list[dict]) -> str:
    """float32 against float64: per case and d run in both on the same scheme,
    each thresholded metric's value in both, their difference and the two verdicts
    ("not judged" where the case does not judge it), then the case's verdict; a row
    whose verdicts differ is marked **differs**."""
    by_key = {(r["case"], r["dx"], r.get("dtype")): r for r in records}
    rows = []
    for (case, dx, dtype), r64 in by_key.items():
        r32 = by_key.get((case, dx, "float32"))
        if dtype != "float64" or r32 is None:
            continue
        if r32.get("scheme", PRE_SCHEME) != r64.get("scheme", PRE_SCHEME):
            continue  # records of different numerics compare nothing
        for k in r64.get("thresholds", {}):
            if k not in r32.get("metrics", {}):
                continue
            v64, v32 = r64["metrics"][k], r32["metrics"][k]
            ok64, ok32 = r64.get("checks", {}).get(k), r32.get("checks", {}).get(k)
            mark = "" if ok64 == ok32 else " **differs**"
            rows.append(
                [case, dx, k, _fmt(v64), _fmt(v32), _fmt(v32 - v64)]
                + [f"{verdict(ok64)} / {verdict(ok32)}{mark}"]
            )
        same = r64["passed"] == r32["passed"]
        rows.append(
            [case, dx, "**case verdict**", "", "", ""]
            + [
                f"{verdict(r64['passed'])} / {verdict(r32['passed'])}"
                + ("" if same else " **differs**")
            ]
        )
    return markdown(PRECISION_COLUMNS, rows)


def write(
    folder: str | Path = "benchmarks/results",
    docs: str | Path = "docs/validation.md",
    readme: str | Path | None = "README.md",
) -> str:
    """Render the tables into ``docs`` and the summary into the README's marked section;
    returns the summary."""
    recs = load_records(folder)
    short = summary(recs)
    machine = ""
    if recs and "machine" in recs[0].get("solver", {}):
        machine = str(recs[0]["solver"]["machine"])
    Path(docs).parent.mkdir(parents=True, exist_ok=True)
    io.atomic_write_text(
        docs,
        f"# Validation results\n\nGenerated by `porisph table` from `{folder}`.\n\n"
        "## Summary\n\nOne line per case at the d it is judged at (float64): the judged "
        "metric nearest its bound; run time = wall + compile.\n\n"
        f"{short}\n## Every record\n\n{table(recs)}{machine}"
        "\n\n## float32 against float64\n\nThe cases recorded in both float types (same d, "
        "same machine; float32 runs CG to 1e-5, float64 to the case's tolerance):\n\n"
        f"{precision_table(recs)}",
    )
    if readme:
        splice(readme, short, BEGIN, END)
    return short


def splice(readme: str | Path, text: str, begin: str = BEGIN, end: str = END) -> bool:
    """Replace what lies between the ``begin`` and ``end`` markers of ``readme`` by
    ``text``; False (nothing written) when the file or a marker is missing."""
    if not Path(readme).exists():
        return False
    body = Path(readme).read_text()
    if begin not in body or end not in body:
        return False
    head, rest = body.split(begin, 1)
    _, tail = rest.split(end, 1)
    io.atomic_write_text(readme, f"{head}{begin}\n{text}{end}{tail}")
    return True
