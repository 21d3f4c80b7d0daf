"""The sheet-pile design study (``porisph_jax.design``) on configs/sheet_pile_design.toml:
throughput, grid convergence of the design quantity, and the SPH check.

    python benchmarks/sheet_pile_design.py throughput [--h 0.01]
    python benchmarks/sheet_pile_design.py convergence [--h 0.02 0.01 0.005 0.0025]
    python benchmarks/sheet_pile_design.py sph [--dx 0.02]

``throughput``: the whole study (every design of the config's [design] table, one vmap
per batch of geometries, compilation timed apart), wall and process CPU time, the load
of the machine; writes benchmarks/results/sheet_pile_design_throughput.json and the
study's outputs into runs/sheet_pile_design/.

``convergence``: for five geometries (no pile; the harbour-side pile at x = 0.17 m with
tips 0.35, 0.31 and 0.23 m; both piles at 0.01 / 0.17 m, tip 0.23 m) at the design's
level difference: the exit-zone mean and max |i|, the safety factor, the discharge and
the critical level difference at each grid spacing; the observed order and the
Richardson estimate of each from the three finest grids, and each grid's departure
from it. Writes benchmarks/results/sheet_pile_design_convergence.json.

``sph``: the study at the config's h (the throughput run's, runs/sheet_pile_design/, where
it exists and no --h is given), then the chosen design and its two neighbours as
SPH jobs at d (one after another, into runs/sheet_pile_design_sph/), their gauges and
exit-zone gradients against the steady solver's, and the ranking; writes
benchmarks/results/sheet_pile_design_sph.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from porisph_jax import design, io, job  # noqa: E402
from porisph_jax.config import load_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "sheet_pile_design.toml"
RESULTS = Path(__file__).parent / "results"
STUDY = ROOT / "runs" / "sheet_pile_design" / "design.json"  # the throughput run's study
TOP = 0.43
GEOMETRIES = (
    design.Geometry("none", None, None, None, TOP),
    design.Geometry("harbour", None, 0.17, 0.35, TOP),
    design.Geometry("harbour", None, 0.17, 0.31, TOP),
    design.Geometry("harbour", None, 0.17, 0.23, TOP),
    design.Geometry("both", 0.01, 0.17, 0.23, TOP),
)
QUANTITIES = ("mean_abs", "max_abs", "safety_factor", "discharge", "dH_critical")


def throughput(h: float | None) -> dict:
    cfg = load_config(CONFIG)
    load = os.getloadavg()
    t0 = time.perf_counter()
    res = design.run(cfg, h=h, progress=True)
    total = time.perf_counter() - t0
    design.write(res, STUDY.parent, cfg)
    t = res["timing"]
    print(
        f"{t['designs']} designs at h = {res['h']:g} m: {t['wall_s']:.1f} s wall, "
        f"{t['cpu_s']:.1f} s CPU (+ compile {t['compile_s']:.1f} s); critical levels "
        f"{t['critical_s']:.1f} s; whole study {total:.1f} s; load {load}"
    )
    return {
        "config": str(CONFIG.relative_to(ROOT)),
        "h": res["h"],
        "cells": res["cells"],
        **t,
        "study_s": total,
        "load_average_before": list(load),
        "load_average_after": list(os.getloadavg()),
        "chosen": res["chosen"],
        "machine": job.machine(),
    }


def at_spacing(cfg, h: float) -> dict:
    study = design.make_study(cfg, h)
    cuts = design.cuts_of(study, GEOMETRIES)
    dh = cfg.design.level_difference
    t0 = time.perf_counter()
    m, _ = design.evaluate(study, cuts, np.full(len(GEOMETRIES), dh))
    n = len(GEOMETRIES)
    known = ((np.zeros(n), np.zeros(n)), (np.full(n, dh), m["mean_abs"]))
    dh_c, _, solves = design.critical_levels(study, cuts, known)
    rows = []
    for k, geom in enumerate(GEOMETRIES):
        rows.append(
            {
                "geometry": geom.position + ("" if geom.tip is None else f" tip {geom.tip:g}"),
                "mean_abs": float(m["mean_abs"][k]),
                "max_abs": float(m["max_abs"][k]),
                "safety_factor": study.i_c / float(m["mean_abs"][k]),
                "discharge": float(m["discharge"][k]),
                "dH_critical": float(dh_c[k]),
                "picard": int(m["picard"][k]),
            }
        )
    wall = time.perf_counter() - t0
    print(f"h = {h:g} m: " + "; ".join(f"{r['mean_abs']:.4f} ({r['max_abs']:.3f})" for r in rows))
    return {
        "h": h,
        "cells": int(np.sum(np.asarray(study.problem.base.active))),
        "exit_cells": int(np.sum(np.asarray(study.problem.zone))),
        "rows": rows,
        "critical_solves": solves,
        "wall_s": wall,
    }


def richardson(values, ratio: float = 2.0) -> dict:
    """Observed order p and the extrapolated value of the three finest (coarse to fine)."""
    a, b, c = values[-3:]
    if (a - b) * (b - c) <= 0.0:
        return {"order": None, "extrapolated": None, "note": "not monotone"}
    p = math.log(abs(a - b) / abs(b - c)) / math.log(ratio)
    return {"order": p, "extrapolated": c + (c - b) / (ratio**p - 1.0)}


def convergence(spacings) -> dict:
    cfg = load_config(CONFIG)
    levels = [at_spacing(cfg, h) for h in spacings]
    table = []
    for k, geom in enumerate(GEOMETRIES):
        entry = {"geometry": levels[0]["rows"][k]["geometry"]}
        for q in QUANTITIES:
            vals = [lev["rows"][k][q] for lev in levels]
            r = richardson(vals)
            entry[q] = {
                "values": vals,
                **r,
                "departure": None
                if r["extrapolated"] is None
                else [v / r["extrapolated"] - 1.0 for v in vals],
                "change_last": vals[-1] / vals[-2] - 1.0,
            }
        table.append(entry)
        mean = entry["mean_abs"]
        print(
            f"{entry['geometry']}: mean |i| order {mean['order']}, departure "
            f"{mean['departure']}; max |i| {entry['max_abs']['values']}"
        )
    return {
        "config": str(CONFIG.relative_to(ROOT)),
        "level_difference": cfg.design.level_difference,
        "spacings": list(spacings),
        "by_spacing": levels,
        "by_geometry": table,
        "machine": job.machine(),
    }


def sph(dx: float | None, h: float | None) -> dict:
    cfg = load_config(CONFIG)
    if STUDY.exists() and h is None:
        res = json.loads(STUDY.read_text())
        print(f"the study of {STUDY} (h = {res['h']:g} m)")
    else:
        res = design.run(cfg, h=h, progress=True)
    out = ROOT / "runs" / "sheet_pile_design_sph"
    t0 = time.perf_counter()
    check = design.sph_check(cfg, res, out, dx=dx, progress=False)
    check["wall_total_s"] = time.perf_counter() - t0
    check["steady_h"] = res["h"]
    check["machine"] = job.machine()
    for c in check["designs"]:
        print(
            f"{c['layout']} {c['sea_x']}/{c['harbour_x']} tip {c['tip']}: exit mean |i| SPH "
            f"{c['exit_mean_sph']:.4f}, steady (job) {c['exit_mean_steady']:.4f}, study "
            f"{c['study_mean_abs']:.4f}; gauges RMS {1e3 * c['gauge_rms']:.1f} mm; "
            f"wall {c['wall_s']:.0f} s"
        )
    print("ranking", check["ranking"], "same:", check["same_ranking"])
    return check


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=("throughput", "convergence", "sph"))
    ap.add_argument("--h", type=float, nargs="+", help="grid spacing(s) [m]")
    ap.add_argument("--dx", type=float, help="d of the SPH check [m] (default design.sph_dx)")
    args = ap.parse_args()
    if args.what == "throughput":
        out = throughput(args.h[0] if args.h else None)
    elif args.what == "convergence":
        out = convergence(args.h or (0.02, 0.01, 0.005, 0.0025))
    else:
        out = sph(args.dx, args.h[0] if args.h else None)
    path = RESULTS / f"sheet_pile_design_{args.what}.json"
    io.write_json(path, out)
    print("wrote", path)


if __name__ == "__main__":
    main()
