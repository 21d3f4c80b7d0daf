"""The exit-zone gradient against the water-level difference, Case 1 and Case 2, by the
steady Darcy-Forchheimer solver (issue 6's caisson sweep, steady part).

The harbour level stays at 0.465 m; the sea level is 0.465 + dH for dH = 50 ... 150 mm
(the configs' 0.565 m is dH = 100 mm; a harbour level below the crest, 0.43 m, would
need a phreatic surface, which the steady solver does not model). For each case: the exit-zone mean and max |i|, and
the level difference at which the mean reaches i_c (extrapolated linearly from the last
two points when it is beyond the range). Writes
benchmarks/results/caisson_level_sweep_steady.json.

    python benchmarks/caisson_level_sweep.py [--h 0.005]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from porisph_jax import assessment, seepage  # noqa: E402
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
    means = np.array([r["exit_mean"] for r in rows])
    i_c = rows[0]["i_c"]
    above = np.flatnonzero(means >= i_c)
    if above.size:
        k = int(above[0])
        reach = float(np.interp(i_c, means[max(k - 1, 0) : k + 1], DIFFS[max(k - 1, 0) : k + 1]))
        how = "interpolated"
    else:  # the mean grows nearly linearly with dH: extrapolate from the last two points
        slope = (means[-1] - means[-2]) / (DIFFS[-1] - DIFFS[-2])
        reach = float(DIFFS[-1] + (i_c - means[-1]) / slope)
        how = "extrapolated beyond 150 mm"
    return {"case": case, "h": h, "rows": rows, "dH_at_i_c": reach, "dH_at_i_c_how": how}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--h", type=float, default=0.005)
    args = ap.parse_args()
    out = {"solver": "porisph_jax.seepage", "cases": [sweep(c, args.h) for c in (1, 2)]}
    for c in out["cases"]:
        means = ", ".join(f"{r['dH'] * 1e3:.0f} mm: {r['exit_mean']:.3f}" for r in c["rows"])
        print(f"case {c['case']}: exit-zone mean |i| {means}; reaches i_c = "
              f"{c['rows'][0]['i_c']:.3f} at dH = {c['dH_at_i_c'] * 1e3:.0f} mm ({c['dH_at_i_c_how']})")
    path = Path(__file__).parent / "results" / "caisson_level_sweep_steady.json"
    path.write_text(json.dumps(out, indent=1))
    print("wrote", path)


if __name__ == "__main__":
    main()
