"""The exit-zone gradient against the water-level difference, Case 1 and Case 2, by the
steady Darcy-Forchheimer solver and by SPH (the caisson sweep).

The harbour level stays at 0.465 m; the sea level is 0.465 + dH for dH = 50 ... 150 mm
(the configs' 0.565 m is dH = 100 mm; a harbour level below the crest, 0.43 m, would
need a phreatic surface, which the steady solver does not model). For each case: the
exit-zone mean and max |i|, and the level difference at which the mean reaches i_c
(extrapolated linearly from the last two points when it is beyond the range). Writes
benchmarks/results/caisson_level_sweep_steady.json.

    python benchmarks/caisson_level_sweep.py [--h 0.005]
    python benchmarks/caisson_level_sweep.py --sph [--dx 0.02] [--collect]

``--sph``: the same five levels by SPH through ``porisph_jax.sweep`` (what ``porisph
sweep CONFIG --set basin[0].level=0.515,0.54,0.565,0.59,0.615 --out
runs/level_sweep/dx<d>/caseN`` runs: one full job per level, basins, gauges, steady solver
at min(d/2, 5 mm)), into runs/level_sweep/dx<d>/caseN; ``--collect`` reads those
folders' ``sweep.json`` instead of running; ``--dh-mm 50,100,150`` a shorter list.
Writes benchmarks/results/caisson_level_sweep_sph_dx<d>.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from porisph_jax import assessment, job, seepage  # noqa: E402
from porisph_jax.cli import default_config  # noqa: E402
from porisph_jax.config import load_config  # noqa: E402

DIFFS = np.arange(0.05, 0.1501, 0.025)


def sweep(case: int, h: float) -> dict:
    cfg = load_config(default_config().parent / f"caisson_case{case}.toml")
    zone = assessment.exit_zone(cfg)
    harbour_level = cfg.basin[1].level
    rows = []
    for dh in DIFFS:
        harbour = cfg.override({"basin[0].level": float(harbour_level + dh)})
        t0 = time.perf_counter()
        res = seepage.solve(assessment.section_from_config(harbour), h)
        z = res.exit_zone(zone)
        rows.append(
            {
                "dH": float(dh),
                "exit_mean": z.mean_abs,
                "exit_max": z.max_abs,
                "i_c": z.i_c,
                "discharge": float(res.discharge(0.0925)),
                "wall_s": time.perf_counter() - t0,
            }
        )
    return {"case": case, "h": h, "rows": rows, **level_at_i_c(rows)}


def level_at_i_c(rows: list[dict], key: str = "exit_mean") -> dict:
    """The level difference at which the exit-zone mean ``key`` reaches i_c."""
    diffs = np.array([r["dH"] for r in rows])
    means = np.array([r[key] for r in rows])
    i_c = rows[0]["i_c"]
    above = np.flatnonzero(means >= i_c)
    if np.any(np.diff(means) <= 0.0):
        return {
            "dH_at_i_c": None,
            "dH_at_i_c_how": "not determined: the mean does not grow with dH",
        }
    if above.size:
        k = int(above[0])
        reach = float(np.interp(i_c, means[max(k - 1, 0) : k + 1], diffs[max(k - 1, 0) : k + 1]))
        how = "interpolated"
    else:  # the mean grows nearly linearly with dH: extrapolate from the last two points
        slope = (means[-1] - means[-2]) / (diffs[-1] - diffs[-2])
        reach = float(diffs[-1] + (i_c - means[-1]) / slope)
        how = f"extrapolated beyond {diffs[-1] * 1e3:.0f} mm"
    return {"dH_at_i_c": reach, "dH_at_i_c_how": how}


def sph_sweep(case: int, dx: float, collect: bool, diffs=DIFFS) -> dict:
    """Case ``case`` by SPH at d = ``dx``, one job per level (module docstring)."""
    from porisph_jax import sweep as sw

    folder = Path("runs") / "level_sweep" / f"dx{dx:g}" / f"case{case}"
    if collect:
        results = json.loads((folder / "sweep.json").read_text())
    else:
        cfg = job.with_resolution(
            load_config(default_config().parent / f"caisson_case{case}.toml"), dx
        )
        harbour = cfg.basin[1].level
        levels = [float(harbour + dh) for dh in diffs]
        results = sw.sweep(cfg, {"basin[0].level": levels}, out=folder, progress=True)
        sw.write(results, folder)
    rows = []
    for r in results:
        harbour = r["job"]["basins"]["harbour"]["target"]
        row = {"dH": r["values"]["basin[0].level"] - harbour}
        for k in (
            "exit_mean_sph",
            "exit_max_sph",
            "exit_mean_steady",
            "exit_max_steady",
            "i_c",
            "gauge_rms",
            "gauge_max",
            "level_error_max",
            "n_particles",
            "wall_s",
            "compile_s",
        ):
            row[k] = r[k]
        row["steps"] = r["job"]["solver"]["steps"]
        rows.append(row)
    return {
        "case": case,
        "dx": dx,
        "rows": rows,
        "sph": level_at_i_c(rows, "exit_mean_sph"),
        "steady": level_at_i_c(rows, "exit_mean_steady"),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--h", type=float, default=0.005)
    ap.add_argument("--sph", action="store_true", help="the SPH sweep (module docstring)")
    ap.add_argument("--dx", type=float, default=0.02)
    ap.add_argument("--collect", action="store_true", help="read runs/level_sweep instead")
    ap.add_argument("--dh-mm", help="level differences [mm], e.g. 50,100,150 (default 50..150)")
    args = ap.parse_args()
    diffs = DIFFS if not args.dh_mm else np.array([float(v) for v in args.dh_mm.split(",")]) / 1e3
    if args.sph:
        out = {
            "solver": "porisph_jax SPH (porisph sweep)",
            "machine": job.machine(),
            "cases": [sph_sweep(c, args.dx, args.collect, diffs) for c in (1, 2)],
        }
        for c in out["cases"]:
            means = ", ".join(
                f"{r['dH'] * 1e3:.0f} mm: {r['exit_mean_sph']:.3f} ({r['exit_mean_steady']:.3f})"
                for r in c["rows"]
            )
            print(
                f"case {c['case']}: exit-zone mean |i| SPH (steady) {means}; i_c reached: "
                f"SPH {c['sph']}, steady {c['steady']}"
            )
        name = f"caisson_level_sweep_sph_dx{args.dx:g}.json"
    else:
        out = {"solver": "porisph_jax.seepage", "cases": [sweep(c, args.h) for c in (1, 2)]}
        for c in out["cases"]:
            means = ", ".join(f"{r['dH'] * 1e3:.0f} mm: {r['exit_mean']:.3f}" for r in c["rows"])
            print(
                f"case {c['case']}: exit-zone mean |i| {means}; reaches i_c = "
                f"{c['rows'][0]['i_c']:.3f} at dH = {c['dH_at_i_c'] * 1e3:.0f} mm "
                f"({c['dH_at_i_c_how']})"
            )
        name = "caisson_level_sweep_steady.json"
    path = Path(__file__).parent / "results" / name
    path.write_text(json.dumps(out, indent=1))
    print("wrote", path)


if __name__ == "__main__":
    main()
