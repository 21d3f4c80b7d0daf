"""Grid convergence of the steady seepage solver on the caisson's reference section.

    python benchmarks/seepage_convergence.py [--h 0.02 0.01 0.005 0.0025] [--repeats 3]

For each spacing h and each case (1: no sheet piles, 2: the two sheet piles), solves
``seepage.caisson_section`` and prints the 17 gauge heads relative to the datum
(Piezo = phi - 0.45 m), the exit-zone mean and max |i|, the discharge under the
caisson, the Picard solves, CG iterations and the wall time (median of the repeats,
after a first call that compiles for the grid's shape: compilation excluded). Also the
differences between successive grids and the observed order, and the Case 2 / Case 1
exit-gradient ratio. Writes benchmarks/results/seepage_convergence.json.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from porisph_jax import seepage  # noqa: E402

OUT = Path(__file__).parent / "results" / "seepage_convergence.json"


def run(case: int, h: float, repeats: int) -> dict:
    section = seepage.caisson_section(sheet_piles=case == 2)
    t0 = time.perf_counter()
    res = seepage.solve(section, h)
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = seepage.solve(section, h)
        times.append(time.perf_counter() - t0)
    zone = res.exit_zone(seepage.CAISSON_EXIT_ZONE)
    inflow, outflow = res.boundary_flux()
    lines = [res.discharge(x) for x in (0.03, 0.0925, 0.15)]
    return {
        "case": case,
        "h": h,
        "cells": int(res.active.sum()),
        "piezo": (res.head_at(seepage.CAISSON_GAUGES) - seepage.CAISSON_DATUM).tolist(),
        "exit_mean_abs_i": zone.mean_abs,
        "exit_max_abs_i": zone.max_abs,
        "exit_mean_upward_i": zone.mean_upward,
        "exit_cells": zone.n_points,
        "discharge": lines[1],
        "discharge_spread": (max(lines) - min(lines)) / lines[1],
        "inflow": inflow,
        "outflow": outflow,
        "picard_solves": res.picard_iterations,
        "cg_iterations": res.cg_iterations,
        "residual": res.residual,
        "converged": res.converged,
        "wall_s": float(np.median(times)),
        "first_call_s": first,
        "verdict": zone.verdict(),
    }


def convergence(rows: list[dict]) -> list[dict]:
    """Max gauge difference and discharge difference between successive grids, and the
    observed orders log2(d_coarse / d_fine)."""
    out, prev = [], None
    for a, b in zip(rows, rows[1:], strict=False):
        d = float(np.max(np.abs(np.subtract(a["piezo"], b["piezo"]))))
        dq = abs(a["discharge"] - b["discharge"])
        row = {"h_coarse": a["h"], "h_fine": b["h"], "max_gauge_diff": d, "discharge_diff": dq}
        if prev is not None:
            row["gauge_order"] = math.log2(prev["max_gauge_diff"] / d)
            row["discharge_order"] = math.log2(prev["discharge_diff"] / dq)
        out.append(row)
        prev = row
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--h", type=float, nargs="+", default=[0.02, 0.01, 0.005, 0.0025])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    results = {"gauges": seepage.CAISSON_GAUGES.tolist(), "datum": seepage.CAISSON_DATUM}
    for case in (1, 2):
        rows = []
        for h in args.h:
            r = run(case, h, args.repeats)
            rows.append(r)
            print(
                f"case {case} h={h * 1e3:5.1f} mm cells={r['cells']:6d} "
                f"exit mean|i|={r['exit_mean_abs_i']:.4f} max|i|={r['exit_max_abs_i']:.4f} "
                f"Q={r['discharge']:.6e} m2/s picard={r['picard_solves']} "
                f"cg={r['cg_iterations']} wall={r['wall_s']:.2f} s",
                flush=True,
            )
            print("   piezo [mm]:", " ".join(f"{1e3 * p:7.2f}" for p in r["piezo"]), flush=True)
        results[f"case{case}"] = rows
        results[f"case{case}_convergence"] = conv = convergence(rows)
        for c in conv:
            print("  ", {k: round(v, 6) if isinstance(v, float) else v for k, v in c.items()})
    results["exit_ratio_case2_case1"] = {
        str(a["h"]): b["exit_mean_abs_i"] / a["exit_mean_abs_i"]
        for a, b in zip(results["case1"], results["case2"], strict=True)
    }
    print("Case2/Case1 exit mean |i|:", results["exit_ratio_case2_case1"])
    results["machine"] = {"backend": jax.default_backend(), "devices": str(jax.devices())}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(results, indent=1, allow_nan=False) + "\n")
    print("wrote", OUT)


if __name__ == "__main__":
    main()
