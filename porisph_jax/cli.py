"""Command line: ``porisph run | validate | cases | table | calibrate | sweep | bench``.

    porisph run [CONFIG] [--out DIR] [--dx D] [--t-end T] [--restart CHECKPOINT]
                [--checkpoint-frames N]
    porisph validate CASE [--dx D] [--json FILE] [--dtype float32|float64]
    porisph cases [--results DIR]
    porisph table [--results DIR]
    porisph calibrate CONFIG OBS [--fit KEY,KEY] [--method gauss-newton|lbfgs] [--jacobian fd]
                [--max-iter N] [--dx D] [--json FILE]
    porisph sweep CONFIG --set KEY=V1,V2,... [--set ...] [--out DIR] [--dx D]
                [--t-end T] [--sequential]
    porisph design CONFIG [--out DIR] [--h H] [--sph] [--sph-dx D]
    porisph bench [CASES...] [--dx D [D ...]] [--dtype float32|float64] [--repeats R]

Errors in the input (config keys, missing files, a checkpoint of another scene or a
corrupt one) are reported as one clear line and exit code 2, never as a traceback; a run
that stops (non-finite values, CFL) exits with code 1 after saving its last good state
in ``OUT/checkpoint.h5``. ``validate`` exits 0 when the case passes, 1 when it fails
and 3 when it ran at a d other than the case's judged one (NOT JUDGED).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from porisph_jax.config import ConfigError, load_config

DEFAULT_CONFIG = "caisson_case1.toml"  # the main job: Case 1 of the caisson breakwater


def default_config() -> Path:
    """The bundled default scene (``configs/`` of the repository, in the package as
    ``porisph_jax/configs``)."""
    from importlib import resources

    return Path(str(resources.files("porisph_jax").joinpath("configs", DEFAULT_CONFIG)))


def _run(args) -> int:
    from porisph_jax import job, simulate

    path = Path(args.config) if args.config else default_config()
    cfg = job.with_resolution(load_config(path), args.dx, args.t_end)
    if args.checkpoint_frames is not None:
        cfg = cfg.replace(checkpoint_frames=args.checkpoint_frames)
    out = Path(args.out) if args.out else Path("runs") / cfg.scene.name
    start = f" from {args.restart}" if args.restart else ""
    print(f"porisph: running {cfg.scene.name} ({path}){start} -> {out}", file=sys.stderr)
    try:
        summary = job.run_config(cfg, out, progress=not args.quiet, restart=args.restart)
    except simulate.SimulationError as err:
        print(f"porisph: the run stopped: {err}", file=sys.stderr)
        return 1
    solver = summary["solver"]
    print(
        f"porisph: {summary['n_particles']} particles, {solver['steps']} steps, "
        f"wall {summary['wall_s']:.1f} s (+ compile {summary['compile_s']:.1f} s), "
        f"median CG {solver['cg_iters_median']:.0f} it; output in {out}",
        file=sys.stderr,
    )
    gone = summary["left_domain"]
    if gone["count"]:
        print(
            f"porisph: warning: {gone['count']} fluid particle(s) left the domain (first "
            f"seen after step {gone['first_step']}): see left_domain in summary.json",
            file=sys.stderr,
        )
    return 0


_VERDICT = {True: "PASSED", False: "FAILED", None: "NOT JUDGED"}
_EXIT = {True: 0, False: 1, None: 3}  # pass, fail, not judged (bad input: 2)


def _validate(args) -> int:
    from porisph_jax import cases, io
    from porisph_jax.simulate import SimulationError

    try:
        res = cases.run_case(args.case, dx=args.dx, progress=not args.quiet, dtype=args.dtype)
    except SimulationError as err:  # the reason the run stopped, not a traceback
        print(f"porisph validate {args.case}: the run stopped: {err}", file=sys.stderr)
        return 1
    text = json.dumps(io.jsonable(res), indent=2)
    if args.json:
        io.atomic_write_text(args.json, text)
    metrics = ", ".join(f"{k} {v:.4g}" for k, v in res["metrics"].items() if isinstance(v, float))
    judged = "" if res["passed"] is not None else f", judged at dx {res['judged_dx']:g} only"
    print(
        f"porisph validate {args.case}: {_VERDICT[res['passed']]} "
        f"(dx {res['dx']}{judged}, {res['n_particles']} particles, {res['steps']} steps, "
        f"wall {res['wall_s']:.1f} s, compile {res['compile_s']:.1f} s): {metrics}"
    )
    return _EXIT[res["passed"]]


def _cases(args) -> int:
    from porisph_jax import cases

    seconds = cases.expected_seconds(args.results)
    rows = [f"{'case':<22} {'judged d [m]':>12} {'dim':>4} {'expected run':>14}"]
    for name in cases.CASES:
        cfg = cases.load_case(name)
        t = seconds.get(name)
        took = "no record" if t is None else f"{t:.0f} s" if t < 120 else f"{t / 60:.0f} min"
        rows.append(f"{name:<22} {cases.judged_dx(name):>12g} {cfg.scene.dim:>4} {took:>14}")
    print("\n".join(rows))
    print(f"(expected run: wall + compile time of the records in {args.results})")
    return 0


def _table(args) -> int:
    from porisph_jax import report

    print(report.write(args.results, args.docs, args.readme), end="")
    return 0


def _calibrate(args) -> int:
    from porisph_jax import calibrate, io, job, simulate
    from porisph_jax.scene import build_scene

    cfg = job.reachable_cg_rtol(job.with_resolution(load_config(args.config), args.dx))
    obs = calibrate.load_observations(args.obs)
    keys = [k.strip() for k in args.fit.split(",") if k.strip()] if args.fit else None
    job.enable_dtype(cfg)
    scene = build_scene(cfg)
    print(f"porisph: calibrating {cfg.scene.name} against {args.obs}", file=sys.stderr)
    try:
        res = calibrate.calibrate(
            scene,
            obs,
            keys,
            method=args.method,
            max_iter=args.max_iter,
            max_evaluations=args.max_evaluations,
            checkpoint=args.checkpoint,
            jacobian=args.jacobian,
            fd_step=args.fd_step,
        )
    except simulate.SimulationError as err:
        print(f"porisph: a calibration run stopped: {err}", file=sys.stderr)
        return 1
    summary = res.summary()
    if args.json:
        io.write_json(args.json, summary)
    for key, v in summary["parameters"].items():
        print(
            f"{key}: {v['initial']:.6g} -> {v['fitted']:.6g} (std error {v['std_error']:.3g}, "
            f"dF/dtheta {v['dmisfit_dtheta']:.3g})"
        )
    stop = "" if res.converged else f" ({calibrate.STOP_REASONS[res.stop_reason]})"
    print(
        f"porisph calibrate: misfit {res.history[0]['misfit']:.4g} -> {res.misfit:.4g} in "
        f"{res.iterations} iterations ({res.evaluations} model evaluations, {res.method}), "
        f"wall {res.wall_s:.1f} s{stop}"
    )
    return 0


def _sweep(args) -> int:
    from porisph_jax import job, simulate, sweep

    cfg = job.with_resolution(load_config(args.config), args.dx, args.t_end)
    sets: dict = {}
    for text in args.set or []:
        key, values = sweep.parse_set(text)
        if key in sets:
            raise ConfigError("--set", key, "given twice")
        sets[key] = values
    if not sets:
        raise ConfigError("--set", "--set", "nothing to sweep: give --set KEY=V1,V2,...")
    out = Path(args.out) if args.out else Path("runs") / f"{cfg.scene.name}_sweep"
    try:
        results = sweep.sweep(
            cfg, sets, batched=not args.sequential, progress=not args.quiet, out=out
        )
    except simulate.SimulationError as err:
        print(f"porisph: a sweep run stopped: {err}", file=sys.stderr)
        return 1
    table = sweep.write(results, out)
    print(f"porisph sweep: {len(results)} variant(s); table {table}")
    bad = ", ".join(str(i) for i in sweep.failed(results))
    if bad:
        print(f"porisph: sweep variant(s) {bad} failed (see {table})", file=sys.stderr)
        return 1
    return 0


def _design(args) -> int:
    from porisph_jax import design

    return design.command(args)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="porisph", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scene (default: the bundled default scene)")
    run.add_argument("config", nargs="?", help="scene TOML file")
    run.add_argument("--out", help="output folder (default runs/<scene name>)")
    run.add_argument("--dx", type=float, help="particle spacing d [m] (dt scales with it)")
    run.add_argument("--t-end", type=float, help="end time [s]")
    run.add_argument("--quiet", action="store_true", help="no progress line")
    run.add_argument(
        "--restart", metavar="CHECKPOINT", help="continue from a checkpoint of this scene"
    )
    run.add_argument(
        "--checkpoint-frames",
        type=int,
        metavar="N",
        help="a checkpoint every N output frames (0: at the end and on a failure only)",
    )
    from porisph_jax import cases

    val = sub.add_parser(
        "validate",
        help="run a bundled validation case at its judged d",
        epilog="cases (judged d and expected run time: porisph cases): " + ", ".join(cases.CASES),
    )
    val.add_argument("case", metavar="CASE", choices=list(cases.CASES), help="the case's name")
    val.add_argument(
        "--dx",
        type=float,
        help="particle spacing d [m] (dt scales with it; default the case's judged d, the "
        "only one judged: any other d is NOT JUDGED, exit code 3)",
    )
    val.add_argument("--json", help="write the result record to this file")
    val.add_argument(
        "--dtype",
        choices=("float32", "float64"),
        help="float type (default: the case's; float32 raises numerics.cg_rtol to 1e-5)",
    )
    val.add_argument("--quiet", action="store_true")
    cas = sub.add_parser("cases", help="list the validation cases: judged d, dim, run time")
    cas.add_argument("--results", default="benchmarks/results", help="the result records")
    tab = sub.add_parser("table", help="render the validation table from result records")
    tab.add_argument("--results", default="benchmarks/results")
    tab.add_argument("--docs", default="docs/validation.md")
    tab.add_argument("--readme", default="README.md")
    cal = sub.add_parser("calibrate", help="fit traced parameters (alpha, beta) to observations")
    cal.add_argument("config", help="scene TOML file")
    cal.add_argument("obs", help="observation TOML file (see porisph_jax.calibrate)")
    cal.add_argument("--fit", help="comma-separated config keys to fit (default: the file's)")
    cal.add_argument("--method", choices=["gauss-newton", "lbfgs"], default="gauss-newton")
    cal.add_argument("--max-iter", type=int, default=20)
    cal.add_argument(
        "--max-evaluations",
        type=int,
        help="the most model runs in all, refused trial steps included (default 3 max-iter + 10)",
    )
    cal.add_argument(
        "--jacobian",
        choices=["forward", "fd"],
        default="forward",
        help="Gauss-Newton's Jacobian: forward mode, or central differences in ln theta",
    )
    cal.add_argument("--fd-step", type=float, default=0.1, help="the difference step in ln theta")
    cal.add_argument("--checkpoint", choices=["chunk", "step", "none"], default="chunk")
    cal.add_argument("--dx", type=float, help="particle spacing d [m] (dt scales with it)")
    cal.add_argument("--json", help="write the calibration record to this file")
    swp = sub.add_parser("sweep", help="run parameter variants (traced ones as one vmap batch)")
    swp.add_argument("config", help="scene TOML file")
    swp.add_argument(
        "--set", action="append", metavar="KEY=V1,V2,...", help="config key and its values"
    )
    swp.add_argument("--out", help="output folder (default runs/<scene name>_sweep)")
    swp.add_argument("--dx", type=float, help="particle spacing d [m] (dt scales with it)")
    swp.add_argument("--t-end", type=float, help="end time [s]")
    swp.add_argument("--sequential", action="store_true", help="no vmap: one run after another")
    swp.add_argument("--quiet", action="store_true")
    des = sub.add_parser("design", help="the sheet-pile design study on the steady solver")
    des.add_argument("config", help="scene TOML file with a [design] table")
    des.add_argument("--out", help="output folder (default runs/<scene name>_design)")
    des.add_argument("--h", type=float, help="steady grid spacing [m] (default design.h)")
    des.add_argument(
        "--sph", action="store_true", help="also run the chosen design and its neighbours by SPH"
    )
    des.add_argument("--sph-dx", type=float, help="d of the SPH check [m] (default design.sph_dx)")
    des.add_argument("--quiet", action="store_true")
    from porisph_jax import bench

    bench.add_parser(sub)
    args = parser.parse_args(argv)
    commands = {
        "run": _run,
        "validate": _validate,
        "cases": _cases,
        "table": _table,
        "calibrate": _calibrate,
        "sweep": _sweep,
        "design": _design,
        "bench": bench.command,
    }
    try:
        return commands[args.command](args)
    except ConfigError as err:
        print(f"porisph: {err}", file=sys.stderr)
        return 2
    except FileNotFoundError as err:
        print(f"porisph: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
