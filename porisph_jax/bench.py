"""Benchmarks: error against run time (``porisph bench``).

    porisph bench [CASES...] [--dx D [D ...]] [--dtype float32|float64] [--repeats R]
                  [--t-end T] [--results FILE] [--docs DIR] [--readme FILE] [--render]

Runs each validation case (``porisph_jax.cases``) at two or three particle spacings, R
times each, and keeps one record per (case, d, dtype): the case's error metrics and
verdict, wall time (median of the repeats, compilation excluded), compile time (median),
particles, steps, particle-steps per second, median and max CG iterations per step, the
share of the run time spent in neighbour-list rebuilds (``job.stats_summary``) and the
machine (``job.machine``). Records are merged into ``benchmarks/results.json`` (a new
record replaces the one with the same key), and rendered into ``docs/benchmarks.md``
(a table, spliced into the README between the ``bench-table`` markers) and one log-log
plot per case of its main error metric against wall time, ``docs/bench_<case>.png``.

``python -m porisph_jax.bench scene3d`` is the entry of ``benchmarks/gpu_run.sh``: the 3D
hydrostatic tank at several spacings, a fixed number of steps each, into the same JSON.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

import numpy as np

from porisph_jax import io, report

BEGIN, END = "<!-- bench-table:begin -->", "<!-- bench-table:end -->"
DEFAULT_CASES = ("hydrostatic", "dam_break")
# spacings per case [m]: the coarse ones fit the 2-core machine, the last is the case's own
DEFAULT_DX = {
    "hydrostatic": (0.04, 0.02, 0.01),
    "hydrostatic_3d": (0.04, 0.02),
    "dam_break": (0.08, 0.04, 0.02),
}
SOLVER_KEYS = ("cg_iters_median", "cg_iters_max", "rebuild_share", "neighbour_rebuilds", "step_ms")


def case_config(name: str, dtype: str | None = None, t_end: float | None = None, overrides=None):
    """The bundled case config in ``dtype``, with ``t_end`` and dotted ``overrides``."""
    from porisph_jax import cases, job

    cfg = job.with_resolution(cases.in_dtype(cases.load_case(name), dtype), None, t_end)
    return cfg.override(overrides) if overrides else cfg


def run_case(name: str, dx: float, cfg, progress: bool = False) -> dict:
    """One run of case ``name`` from ``cfg`` at spacing ``dx``: the case's result record."""
    from porisph_jax import cases

    return importlib.import_module(cases.CASES[name]).run(cfg, dx=dx, progress=progress)


def primary_metric(rec: dict) -> str | None:
    """The error metric a case is judged by first (the first judged one with a
    threshold, else the first with a threshold); None if it has none."""
    floats = [k for k, v in rec["metrics"].items() if isinstance(v, float)]
    with_thr = [k for k in floats if k in rec.get("thresholds", {})]
    judged = [k for k in with_thr if k in rec.get("checks", {})]
    return (judged or with_thr or [None])[0]


def summarise(runs: list[dict], machine: dict) -> dict:
    """One benchmark record from R result records of the same case, d and dtype.

    Timings are medians over the runs; metrics and solver counts are the first run's
    (the runs are deterministic: the same particles every time).
    """
    first = runs[0]
    wall = [float(r["wall_s"]) for r in runs]
    wall_s = float(np.median(wall))
    solver = first.get("solver", {})
    return {
        "case": first["case"],
        "dim": first.get("dim"),
        "dx": first["dx"],
        "dt": first.get("dt"),
        "dtype": first.get("dtype"),
        "n_particles": first["n_particles"],
        "n_fluid": first.get("n_fluid"),
        "steps": first["steps"],
        "repeats": len(runs),
        "wall_s": wall_s,
        "wall_s_runs": wall,
        "compile_s": float(np.median([r["compile_s"] for r in runs])),
        "particle_steps_per_s": first["n_particles"] * first["steps"] / max(wall_s, 1e-12),
        **{k: solver.get(k) for k in SOLVER_KEYS},
        "primary_metric": primary_metric(first),
        "metrics": first["metrics"],
        "thresholds": first.get("thresholds", {}),
        "checks": first.get("checks", {}),
        "passed": first.get("passed"),
        "machine": machine,
    }


def bench_case(
    name: str,
    dx: float,
    repeats: int = 3,
    dtype: str | None = None,
    t_end: float | None = None,
    overrides=None,
    progress: bool = False,
) -> dict:
    """Run case ``name`` at ``dx`` ``repeats`` times; its benchmark record."""
    from porisph_jax import job

    cfg = case_config(name, dtype, t_end, overrides)
    runs = [run_case(name, dx, cfg, progress) for _ in range(max(1, repeats))]
    return summarise(runs, job.machine())


def key(rec: dict) -> tuple:
    return (rec["case"], float(rec["dx"]), rec.get("dtype"))


def merge(old: list[dict], new: list[dict]) -> list[dict]:
    """``old`` records with those of the same (case, d, dtype) as a new one replaced."""
    fresh = {key(r): r for r in new}
    kept = [r for r in old if key(r) not in fresh]
    return sorted(
        kept + list(fresh.values()), key=lambda r: (r["case"], r.get("dtype") or "", -r["dx"])
    )


def load(path: str | Path) -> list[dict]:
    path = Path(path)
    return json.loads(path.read_text())["records"] if path.exists() else []


def _fmt(v, spec=".3g") -> str:
    return "" if v is None else format(v, spec)


COLUMNS = ["case", "d [m]", "dtype", "particles", "steps", "main error (metric)", "verdict"]
COLUMNS += ["wall [s]", "compile [s]", "particle-steps/s", "CG it median / max", "rebuild share"]


def table(records: list[dict]) -> str:
    """Markdown table of benchmark records (one row per case, d, dtype)."""
    rows = []
    for r in records:
        name = r["primary_metric"]
        err = f"{_fmt(r['metrics'][name], '.4g')} ({name})" if name else ""
        rows.append(
            [r["case"], r["dx"], r["dtype"], r["n_particles"], r["steps"], err]
            + [report.verdict(r["passed"]), f"{r['wall_s']:.1f}", f"{r['compile_s']:.1f}"]
            + [_fmt(r["particle_steps_per_s"])]
            + [f"{_fmt(r['cg_iters_median'], '.0f')} / {r['cg_iters_max']}"]
            + [_fmt(r["rebuild_share"], ".1%")]
        )
    return report.markdown(COLUMNS, rows)


def plot(records: list[dict], case: str, path: str | Path) -> Path:
    """Log-log plot of a case's main error metric against wall time, one line per dtype,
    each point labelled with its d; written to ``path`` (PNG, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = [r for r in records if r["case"] == case and r["primary_metric"]]
    fig, ax = plt.subplots(figsize=(5, 4))
    for dtype in sorted({r["dtype"] for r in recs}):
        rs = sorted((r for r in recs if r["dtype"] == dtype), key=lambda r: r["wall_s"])
        t = [max(r["wall_s"], 1e-6) for r in rs]
        e = [max(abs(r["metrics"][r["primary_metric"]]), 1e-300) for r in rs]
        ax.loglog(t, e, "o-", label=dtype)
        for ti, ei, r in zip(t, e, rs, strict=True):
            ax.annotate(f"d={r['dx']:g}", (ti, ei), textcoords="offset points", xytext=(4, 4))
    metric = recs[0]["primary_metric"] if recs else "error"
    ax.set_xlabel("wall time [s] (compilation excluded)")
    ax.set_ylabel(metric)
    ax.set_title(f"{case}: error against run time")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write(
    records: list[dict],
    results: str | Path = "benchmarks/results.json",
    docs: str | Path = "docs",
    readme: str | Path | None = "README.md",
) -> str:
    """Write the records (JSON), the table (docs/benchmarks.md, README) and the plots."""
    io.write_json(results, {"records": records})
    text = table(records)
    docs = Path(docs)
    plots = [
        plot(records, c, docs / f"bench_{c}.png") for c in sorted({r["case"] for r in records})
    ]
    machines = sorted({json.dumps(r["machine"], sort_keys=True) for r in records})
    body = (
        f"# Benchmarks\n\nGenerated by `porisph bench` from `{results}`: wall time is the "
        "median of the repeats, compilation excluded.\n\n"
        + text
        + "\n"
        + "".join(f"![{p.stem}]({p.name})\n" for p in plots)
        + "\nMachine: "
        + "; ".join(machines)
        + "\n"
    )
    io.atomic_write_text(docs / "benchmarks.md", body)
    if readme:
        report.splice(readme, text, BEGIN, END)
    return text


def add_parser(sub) -> None:
    """The ``bench`` subcommand of ``porisph`` (``porisph_jax.cli``)."""
    p = sub.add_parser("bench", help="error against run time of validation cases")
    p.add_argument("cases", nargs="*", help=f"case names (default: {' '.join(DEFAULT_CASES)})")
    p.add_argument("--dx", type=float, nargs="+", help="spacings d [m] (default: per case)")
    p.add_argument("--dtype", choices=("float32", "float64"), help="float type (default: case's)")
    p.add_argument("--repeats", type=int, default=3, help="runs per case and d (median time)")
    p.add_argument("--t-end", type=float, help="end time [s] (default: the case's)")
    p.add_argument("--results", default="benchmarks/results.json")
    p.add_argument("--docs", default="docs")
    p.add_argument("--readme", default="README.md")
    p.add_argument("--render", action="store_true", help="run nothing: re-render the files")
    p.add_argument("--quiet", action="store_true")


def command(args) -> int:
    """Run ``porisph bench``; returns the exit code."""
    from porisph_jax import cases

    if args.render:
        print(write(load(args.results), args.results, args.docs, args.readme), end="")
        return 0
    names = args.cases or list(DEFAULT_CASES)
    unknown = [n for n in names if n not in cases.CASES]
    if unknown:
        print(f"porisph bench: unknown case(s) {', '.join(unknown)}", file=sys.stderr)
        return 2
    new = []
    for name in names:
        for dx in args.dx or DEFAULT_DX.get(name, (None,)):
            rec = bench_case(name, dx, args.repeats, args.dtype, args.t_end, None, not args.quiet)
            print(
                f"porisph bench {name}: d {rec['dx']}, {rec['n_particles']} particles, wall "
                f"{rec['wall_s']:.1f} s (median of {rec['repeats']}), "
                f"{rec['particle_steps_per_s']:.3g} particle-steps/s",
                file=sys.stderr,
            )
            new.append(rec)
    print(write(merge(load(args.results), new), args.results, args.docs, args.readme), end="")
    return 0


# -- 3D scene at several sizes (benchmarks/gpu_run.sh) ---------------------------------

SCENE3D_DX = (0.008, 0.004, 0.0024)  # ~2e4, ~1.5e5, ~1e6 particles in the 0.2x0.2x0.3 m column


def scene3d_main(argv=None) -> int:
    """``python -m porisph_jax.bench scene3d [--dx ...] [--steps N] [--repeats R] [--out F]``:
    the 3D hydrostatic column at each d, ``steps`` steps (t_end = steps dt), the same
    records as ``porisph bench`` (metrics judged at that short time), into ``--out``."""
    ap = argparse.ArgumentParser(prog="python -m porisph_jax.bench scene3d")
    ap.add_argument("--dx", type=float, nargs="+", default=list(SCENE3D_DX))
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    ap.add_argument("--out", default="benchmarks/results/gpu_scene3d.json")
    args = ap.parse_args(argv)
    from porisph_jax import job

    base = case_config("hydrostatic_3d", args.dtype)
    records = []
    for dx in args.dx:
        dt = base.scene.dt * dx / base.scene.dx
        t_end = args.steps * dt
        cfg = job.with_resolution(base.override({"scene.output_every": t_end}), None, t_end)
        runs = [run_case("hydrostatic_3d", dx, cfg) for _ in range(max(1, args.repeats))]
        rec = summarise(runs, job.machine())
        records.append(rec)
        print(
            f"scene3d d {dx}: {rec['n_particles']} particles, {rec['steps']} steps, "
            f"{rec['wall_s']:.2f} s, {rec['particle_steps_per_s']:.3g} particle-steps/s",
            file=sys.stderr,
            flush=True,
        )
        io.write_json(args.out, {"records": records})
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "scene3d":
        sys.exit(scene3d_main(sys.argv[2:]))
    print("usage: python -m porisph_jax.bench scene3d [options]", file=sys.stderr)
    sys.exit(2)
