"""Calibrate traced parameters (alpha, beta per material first) against observations.

Observations (a TOML file, :func:`load_observations`) are time series of probes
(``differentiable.Probe``: mean Darcy velocity, water level, pressure, discharged volume,
discharge) and free-surface profiles (water levels at given x and one time). The
weighted misfit of a parameter vector theta is

    F(theta) = 1/2 sum_k r_k^2,   r_k = sqrt(w_s / n_s) (m_k(theta) - o_k) / sigma_s

over the points k of every series s (n_s points, weight w_s, scale sigma_s: the series'
``sigma``, by default the RMS of its observed values, so that a series counts by its
relative error whatever its units); m_k is the model value at the observation time,
interpolated linearly between the rollout's records.

Two gradient methods, both on z = ln theta (every fitted parameter stays > 0; optional
bounds [lo, hi] per key):

* ``"gauss-newton"`` (Levenberg-Marquardt): the Jacobian dr/dtheta by forward mode
  (``jax.jacfwd``, one pass carrying K tangents); quadratic convergence near the
  optimum; the better choice for a handful of parameters;
* ``"lbfgs"`` (scipy's L-BFGS-B): the gradient dF/dtheta by reverse mode (``jax.grad``
  through the checkpointed rollout, cost independent of K); for many parameters.

``jacobian="fd"`` (Gauss-Newton only) replaces the forward-mode Jacobian by central
differences in ln theta of step ``fd_step`` (2K + 1 runs per evaluation): a secant
Jacobian over a finite range of the parameters. [beyond the thesis] It is for violent
free-surface flows over many steps (the porous dam break of Liu et al. 1999), whose
exact derivative is dominated by the sensitivity of the splash to its events (surface
flags, clamps, rebuilds): there dr/dbeta by forward mode is 270 where the differences
give 56, 6.5 and 5.6 at the steps 1e-3, 0.03 and 0.1 (d = 15 mm, 0.8 s), so
Gauss-Newton on the exact derivative finds no descent; the misfit itself varies
smoothly on the 10 % scale. With several devices visible, the 2K runs of a difference
Jacobian are one vmap batch spread over them (``porisph_jax.devices``); on one device
they run one after another.

:func:`calibrate` returns the fitted values, the sensitivities at the optimum (the
Jacobian, the gradient, the Gauss-Newton standard errors) and the misfit history.
"""

from __future__ import annotations

import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from porisph_jax import devices as devs
from porisph_jax import differentiable as dj
from porisph_jax import xla_options
from porisph_jax.config import ConfigError
from porisph_jax.simulate import steps_to
from porisph_jax.state import Scene

SERIES_KINDS = ("velocity", "level", "pressure", "volume", "discharge")
METHODS = ("gauss-newton", "lbfgs")
JACOBIANS = ("forward", "fd")


@dataclass(frozen=True)
class Series:
    """One observed series: ``values`` (n,) of probe ``kind`` at ``at`` at ``times`` (n,).

    kind: a ``differentiable.Probe`` kind, or "discharge" (the time derivative of the
    "volume" probe at the same ``at`` = (axis, position) [m^D/s]); sigma: the residual
    scale (units of the values); weight: its weight in the misfit; name: for reports.
    """

    kind: str
    times: tuple[float, ...]
    values: tuple[float, ...]
    at: tuple[float, ...] = ()
    sigma: float | None = None
    weight: float = 1.0
    name: str = ""

    @property
    def probe(self) -> dj.Probe:
        return dj.Probe("volume" if self.kind == "discharge" else self.kind, self.at)

    @property
    def scale(self) -> float:
        if self.sigma is not None:
            return float(self.sigma)
        rms = float(np.sqrt(np.mean(np.square(self.values))))
        return rms if rms > 0.0 else 1.0


@dataclass(frozen=True)
class Observations:
    """What to fit against: the series, and (optionally) which parameters and how.

    parameters: config keys to fit (``differentiable.TRACED_KEYS``); bounds: key ->
    (lo, hi) (default (0, inf): every fitted value stays positive); every: steps between
    two rollout records (the interpolation grid); t_end: run length [s] (default: the
    last observation time plus one record interval).
    """

    series: tuple[Series, ...]
    parameters: tuple[str, ...] = ()
    bounds: dict = field(default_factory=dict)
    every: int = 10
    t_end: float | None = None
    source: str = "<observations>"


# --- observation files ----------------------------------------------------------------


def _floats(raw, path: str, source: str) -> tuple[float, ...]:
    if isinstance(raw, (int, float)):
        raw = [raw]
    if not isinstance(raw, list) or not all(isinstance(v, (int, float)) for v in raw):
        raise ConfigError(source, path, f"expected a number or a list of numbers, got {raw!r}")
    return tuple(float(v) for v in raw)


def _series(table: dict, path: str, source: str) -> Series:
    allowed = {"kind", "times", "values", "at", "sigma", "weight", "name"}
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ConfigError(
            source, f"{path}.{unknown[0]}", f"unknown key; allowed: {sorted(allowed)}"
        )
    kind = table.get("kind")
    if kind not in SERIES_KINDS:
        raise ConfigError(source, f"{path}.kind", f"one of {', '.join(SERIES_KINDS)}, got {kind!r}")
    for key in ("times", "values"):
        if key not in table:
            raise ConfigError(source, f"{path}.{key}", "missing")
    times = _floats(table["times"], f"{path}.times", source)
    values = _floats(table["values"], f"{path}.values", source)
    if len(times) != len(values):
        raise ConfigError(source, f"{path}.values", f"{len(values)} values for {len(times)} times")
    if any(t < 0.0 for t in times):
        raise ConfigError(source, f"{path}.times", "times must be >= 0")
    at = _floats(table.get("at", []), f"{path}.at", source)
    need = {"velocity": (0,), "volume": (2,), "discharge": (2,)}.get(kind)
    if need is not None and len(at) not in need:
        raise ConfigError(source, f"{path}.at", f"'{kind}' takes {need[0]} number(s) at")
    weight = float(table.get("weight", 1.0))
    if weight < 0.0:
        raise ConfigError(source, f"{path}.weight", "must be >= 0")
    sigma = table.get("sigma")
    if sigma is not None and not (isinstance(sigma, (int, float)) and sigma > 0):
        raise ConfigError(source, f"{path}.sigma", "must be a number > 0")
    name = str(table.get("name", f"{kind}{list(at) if at else ''}"))
    return Series(kind, times, values, at, None if sigma is None else float(sigma), weight, name)


def _profile(table: dict, path: str, source: str) -> list[Series]:
    """A free-surface profile: water levels ``level`` at ``x`` at one ``time``."""
    for key in ("time", "x", "level"):
        if key not in table:
            raise ConfigError(source, f"{path}.{key}", "missing")
    xs = _floats(table["x"], f"{path}.x", source)
    levels = _floats(table["level"], f"{path}.level", source)
    if len(xs) != len(levels):
        raise ConfigError(source, f"{path}.level", f"{len(levels)} levels for {len(xs)} x")
    t = float(table["time"])
    sigma = table.get("sigma")
    sigma = float(sigma) if sigma is not None else float(np.sqrt(np.mean(np.square(levels))))
    weight = float(table.get("weight", 1.0)) / len(xs)
    return [
        Series("level", (t,), (lv,), (x,), sigma, weight, f"profile t={t:g} x={x:g}")
        for x, lv in zip(xs, levels, strict=True)
    ]


def parse_observations(raw: dict, source: str = "<observations>") -> Observations:
    """Validate an observation table (the TOML layout of :func:`load_observations`)."""
    allowed = {"parameters", "bounds", "every", "t_end", "series", "profile"}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise ConfigError(source, unknown[0], f"unknown key; allowed: {sorted(allowed)}")
    series = [_series(t, f"series[{i}]", source) for i, t in enumerate(raw.get("series", []))]
    for i, t in enumerate(raw.get("profile", [])):
        series += _profile(t, f"profile[{i}]", source)
    if not series:
        raise ConfigError(source, "series", "no [[series]] or [[profile]] to fit against")
    params = raw.get("parameters", [])
    if not isinstance(params, list) or not all(isinstance(p, str) for p in params):
        raise ConfigError(source, "parameters", "expected a list of config keys")
    for key in params:
        if not dj.is_traced_key(key):
            raise ConfigError(
                source,
                "parameters",
                f"'{key}' cannot be fitted; traced: {', '.join(dj.TRACED_KEYS)}",
            )
    bounds = {}
    for key, pair in raw.get("bounds", {}).items():
        lo, hi = _floats(pair, f"bounds.{key}", source)
        if not 0.0 < lo < hi:
            raise ConfigError(source, f"bounds.{key}", "need 0 < lo < hi (fitted on ln theta)")
        bounds[key] = (lo, hi)
    every = raw.get("every", 10)
    if not isinstance(every, int) or every < 1:
        raise ConfigError(source, "every", f"steps between records, an integer >= 1, got {every!r}")
    t_end = raw.get("t_end")
    return Observations(
        tuple(series), tuple(params), bounds, every, None if t_end is None else float(t_end), source
    )


def load_observations(path: str | Path) -> Observations:
    """Read an observation TOML file::

    parameters = ["porous[0].alpha_factor", "porous[0].beta_factor"]  # optional
    every = 10                    # steps between records (optional)
    [bounds]                      # optional, on the fitted values
    "porous[0].alpha_factor" = [0.1, 10.0]
    [[series]]                    # a gauge time series
    kind = "level"                # velocity | level | pressure | volume | discharge
    at = [0.1]                    # level: x; pressure: point; volume: [axis, position]
    times = [0.05, 0.1]
    values = [0.21, 0.23]
    sigma = 0.01                  # optional residual scale; weight = 1.0 optional
    [[profile]]                   # a free-surface profile at one time
    time = 0.1
    x = [0.05, 0.1, 0.15]
    level = [0.22, 0.23, 0.22]
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"observation file not found: {path}")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(str(path), "<file>", f"not valid TOML: {err}") from None
    return parse_observations(raw, str(path))


def _toml_value(v) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def write_observations(obs: Observations, path: str | Path) -> None:
    """Write ``obs`` as a TOML file :func:`load_observations` reads back."""
    lines = []
    if obs.parameters:
        lines.append(f"parameters = {_toml_value(list(obs.parameters))}")
    lines.append(f"every = {obs.every}")
    if obs.t_end is not None:
        lines.append(f"t_end = {obs.t_end!r}")
    if obs.bounds:
        lines.append("[bounds]")
        lines += [f'"{k}" = {_toml_value(list(v))}' for k, v in obs.bounds.items()]
    for s in obs.series:
        lines += ["", "[[series]]", f'kind = "{s.kind}"', f'name = "{s.name}"']
        if s.at:
            lines.append(f"at = {_toml_value(list(s.at))}")
        lines.append(f"times = {_toml_value([float(t) for t in s.times])}")
        lines.append(f"values = {_toml_value([float(v) for v in s.values])}")
        if s.sigma is not None:
            lines.append(f"sigma = {s.sigma!r}")
        lines.append(f"weight = {s.weight!r}")
    Path(path).write_text("\n".join(lines) + "\n")


# --- the misfit -----------------------------------------------------------------------


def probes_of(obs: Observations) -> tuple[tuple[dj.Probe, ...], tuple[int, ...]]:
    """The distinct probes the series need, and each series' probe index."""
    probes: list[dj.Probe] = []
    index = []
    for s in obs.series:
        if s.probe not in probes:
            probes.append(s.probe)
        index.append(probes.index(s.probe))
    return tuple(probes), tuple(index)


def run_length(obs: Observations, dt: float) -> int:
    """Steps of the rollout: to t_end, or one record interval past the last observation."""
    t_end = obs.t_end
    if t_end is None:
        t_end = max(max(s.times) for s in obs.series) + obs.every * dt
    return steps_to(t_end, dt)


def build_model(scene: Scene, obs: Observations, keys=None, checkpoint: str = "chunk"):
    """The ``differentiable.Model`` of a calibration: its probes and run length."""
    keys = tuple(keys or obs.parameters)
    if not keys:
        raise ConfigError(
            obs.source, "parameters", "no parameters to fit (give --fit or parameters)"
        )
    for key in keys:
        dj.check_key(scene.params, key, obs.source)
    probes, _ = probes_of(obs)
    n_steps = run_length(obs, float(scene.params.dt))
    model = dj.Model(scene, keys, n_steps, obs.every, probes, checkpoint)
    last = model.times[-1]
    for i, s in enumerate(obs.series):
        if max(s.times) > last + 1e-12:
            raise ConfigError(
                obs.source, f"series[{i}].times", f"beyond the run's end {last:g} s (t_end)"
            )
    return model


def model_values(records, times: np.ndarray, obs: Observations):
    """(M,) the model values at every observation point (series after series)."""
    _, index = probes_of(obs)
    dt_rec = float(times[1] - times[0]) if len(times) > 1 else 1.0
    out = []
    for s, k in zip(obs.series, index, strict=True):
        t = jnp.asarray(s.times, records.dtype)
        series = records[:, k]
        if s.kind == "discharge":
            hi = jnp.interp(jnp.minimum(t + 0.5 * dt_rec, times[-1]), times, series)
            lo = jnp.interp(jnp.maximum(t - 0.5 * dt_rec, 0.0), times, series)
            span = jnp.minimum(t + 0.5 * dt_rec, times[-1]) - jnp.maximum(t - 0.5 * dt_rec, 0.0)
            out.append((hi - lo) / span)
        else:
            out.append(jnp.interp(t, times, series))
    return jnp.concatenate(out)


def residual_weights(obs: Observations) -> tuple[np.ndarray, np.ndarray]:
    """(M,) observed values and (M,) factors sqrt(w / n) / sigma of the residuals."""
    values, factors = [], []
    for s in obs.series:
        n = len(s.values)
        values += list(s.values)
        factors += [math.sqrt(s.weight / n) / s.scale] * n
    return np.asarray(values), np.asarray(factors)


def make_residuals(model: dj.Model, obs: Observations):
    """``residuals(theta) -> (r (M,), stats)``: the weighted residuals of the misfit."""
    observed, factors = residual_weights(obs)
    times = model.times

    def residuals(theta):
        out = model.outputs(theta)
        m = model_values(out.records, times, obs)
        return jnp.asarray(factors, m.dtype) * (m - jnp.asarray(observed, m.dtype)), out.stats

    return residuals


def make_batch_residuals(model: dj.Model, obs: Observations):
    """``residuals_b(thetas) -> (r (B, M), stats)``: the weighted residuals at every row
    of ``thetas`` (B, K), one batch (``Model.batch_outputs``, every output B first)."""
    observed, factors = residual_weights(obs)
    times = model.times

    def residuals_b(thetas):
        out = model.batch_outputs(thetas)
        m = jax.vmap(lambda rec: model_values(rec, times, obs))(out.records)
        return jnp.asarray(factors, m.dtype) * (m - jnp.asarray(observed, m.dtype)), out.stats

    return residuals_b


def fd_points(z: np.ndarray, step: float) -> np.ndarray:
    """(2K, K) the points z + step e_k (rows 0..K-1) and z - step e_k (rows K..2K-1)."""
    shift = step * np.eye(len(z))
    return np.concatenate([z + shift, z - shift])


def fd_columns(r_points: np.ndarray, step: float) -> np.ndarray:
    """(M, K) the central differences of the residuals (2K, M) at :func:`fd_points`."""
    k = r_points.shape[0] // 2
    return ((r_points[:k] - r_points[k:]) / (2.0 * step)).T


def make_misfit(model: dj.Model, obs: Observations):
    """``misfit(theta) -> (F, stats)``, F = 1/2 |r|^2."""
    residuals = make_residuals(model, obs)

    def misfit(theta):
        r, stats = residuals(theta)
        return 0.5 * jnp.sum(r * r), stats

    return misfit


def predict(scene: Scene, obs: Observations, values: dict) -> np.ndarray:
    """(M,) the model values at the observation points with ``values`` (key -> value)."""
    keys = tuple(values)
    model = build_model(scene, obs, keys, checkpoint="none")
    theta = jnp.asarray([values[k] for k in keys], scene.params.dt.dtype)

    def make(m):
        def fn(th):
            out = m.outputs(th)
            return model_values(out.records, m.times, obs), out.stats

        return xla_options.jit(fn)

    out, _ = dj.run(model, make, theta)
    return np.asarray(out)


def synthetic_observations(scene: Scene, obs: Observations, truth: dict) -> Observations:
    """``obs`` with its values replaced by the solver's at ``truth`` (a twin experiment)."""
    values = predict(scene, obs, truth)
    series, start = [], 0
    for s in obs.series:
        n = len(s.times)
        series.append(
            Series(
                s.kind,
                s.times,
                tuple(values[start : start + n].tolist()),
                s.at,
                s.sigma,
                s.weight,
                s.name,
            )
        )
        start += n
    return Observations(tuple(series), obs.parameters, obs.bounds, obs.every, obs.t_end, obs.source)


# --- the optimisers -------------------------------------------------------------------


@dataclass
class CalibrationResult:
    """Fitted values and what led to them.

    keys: the fitted parameters; initial, values: (K,) start and fitted values;
    misfit: F at the fit; gradient: (K,) dF/dtheta there; jacobian: (M, K) dr/dtheta
    there (the sensitivities of the weighted residuals); std_error: (K,) Gauss-Newton
    standard errors sqrt(diag((J^T J)^-1) 2F / (M - K)) (0 for a perfect fit);
    history: per iteration {iteration, misfit, values, wall_s}; evaluations: rollouts
    with derivatives done (with ``jacobian_kind`` "fd": every residual run); wall_s:
    total (compilation included); converged: the stopping test was met (not the
    iteration cap).
    """

    keys: tuple[str, ...]
    method: str
    initial: np.ndarray
    values: np.ndarray
    misfit: float
    gradient: np.ndarray
    jacobian: np.ndarray
    std_error: np.ndarray
    history: list[dict]
    iterations: int
    evaluations: int
    wall_s: float
    converged: bool
    jacobian_kind: str = "forward"
    stop_reason: str = ""

    def summary(self) -> dict:
        """A JSON-able record."""
        return {
            "method": self.method,
            "jacobian": self.jacobian_kind,
            "parameters": {
                k: {
                    "initial": float(self.initial[i]),
                    "fitted": float(self.values[i]),
                    "dmisfit_dtheta": float(self.gradient[i]),
                    "std_error": float(self.std_error[i]),
                }
                for i, k in enumerate(self.keys)
            },
            "misfit": self.misfit,
            "iterations": self.iterations,
            "evaluations": self.evaluations,
            "wall_s": self.wall_s,
            "converged": self.converged,
            "stop_reason": self.stop_reason,
            "history": self.history,
        }


def _log_bounds(keys, obs: Observations):
    lo = np.array([math.log(obs.bounds[k][0]) if k in obs.bounds else -np.inf for k in keys])
    hi = np.array([math.log(obs.bounds[k][1]) if k in obs.bounds else np.inf for k in keys])
    return lo, hi


def _std_error(jac: np.ndarray, misfit: float) -> np.ndarray:
    m, k = jac.shape
    cov = np.linalg.pinv(jac.T @ jac) * (2.0 * misfit / max(m - k, 1))
    return np.sqrt(np.maximum(np.diag(cov), 0.0))


STOP_REASONS = {
    "converged": "converged",
    "no descent": "not converged: no damped step lowers the misfit (lambda > 1e8)",
    "iteration cap": "not converged: iteration cap (max_iter)",
    "evaluation cap": "not converged: evaluation cap (max_evaluations)",
}


def _gauss_newton(jac_fn, z0, lo, hi, max_iter, tol, t0, history, split=None, max_evals=None):
    """Levenberg-Marquardt on z = ln theta; ``jac_fn(z) -> (r, J_z)`` (numpy).

    ``split = (res_fn, jac_only)``, ``res_fn(z) -> r``, ``jac_only(z) -> J_z``: where
    given, a trial point is judged by its residuals alone and only the Jacobian is taken
    at accepted points (the difference Jacobian costs 2K runs more than r).
    ``max_evals``: the most trial evaluations in all (refused steps count: each is a
    run), None for no cap. Returns (z, r, J_z, evaluations, reason, iterations) with
    reason a key of ``STOP_REASONS``."""
    z = np.clip(z0, lo, hi)
    r, jz = jac_fn(z)
    f = 0.5 * float(r @ r)
    history.append({"iteration": 0, "misfit": f, "values": np.exp(z).tolist(), "wall_s": 0.0})
    lam, evals, reason = 1e-3, 1, "iteration cap"
    it = 0
    while it < max_iter:
        if max_evals is not None and evals >= max_evals:
            reason = "evaluation cap"
            break
        g, h = jz.T @ r, jz.T @ jz
        damp = lam * np.diag(np.maximum(np.diag(h), 1e-12))
        dz = -np.linalg.solve(h + damp, g)
        z_new = np.clip(z + dz, lo, hi)
        r_new, jz_new = jac_fn(z_new) if split is None else (split[0](z_new), None)
        evals += 1
        f_new = 0.5 * float(r_new @ r_new)
        if f_new < f:
            if jz_new is None:
                jz_new = split[1](z_new)
            it += 1
            step = float(np.max(np.abs(z_new - z)))
            z, r, jz, f_old, f = z_new, r_new, jz_new, f, f_new
            lam = max(lam / 3.0, 1e-9)
            history.append(
                {
                    "iteration": it,
                    "misfit": f,
                    "values": np.exp(z).tolist(),
                    "wall_s": time.perf_counter() - t0,
                }
            )
            if step < tol or f_old - f <= tol * f_old:
                reason = "converged"
                break
        else:
            lam *= 4.0
            if lam > 1e8:
                reason = "no descent"
                break
    return z, r, jz, evals, reason, it


def calibrate(
    scene: Scene,
    obs: Observations,
    keys=None,
    *,
    method: str = "gauss-newton",
    initial=None,
    max_iter: int = 20,
    max_evaluations: int | None = None,
    tol: float = 1e-8,
    checkpoint: str = "chunk",
    jacobian: str = "forward",
    fd_step: float = 0.1,
    devices=None,
) -> CalibrationResult:
    """Fit ``keys`` (default ``obs.parameters``) of ``scene`` to ``obs`` (module docstring).

    jacobian: "forward" (``jax.jacfwd``) or "fd" (central differences of step
    ``fd_step`` in ln theta; Gauss-Newton only, module docstring). devices: what the
    difference Jacobian's 2K runs are spread over (default: every visible device; on
    one device they run one after another).

    initial: (K,) starting values (default: the scene's). Stops when a step changes no
    ln theta by more than ``tol``, the misfit decreases by less than ``tol`` of itself,
    or after ``max_iter`` accepted iterations, or ``max_evaluations`` model evaluations
    (default 3 max_iter + 10; Gauss-Newton's refused trial steps count, each being a
    run; L-BFGS-B's line-search evaluations likewise, its ``maxfun``); ``stop_reason``
    says which (``STOP_REASONS``). Raises ``SimulationError`` for a rollout
    that goes non-finite; the neighbour buffer grows if it overflows.
    """
    if method not in METHODS:
        raise ConfigError(obs.source, "method", f"one of {', '.join(METHODS)}, got {method!r}")
    if jacobian not in JACOBIANS or (jacobian == "fd" and method != "gauss-newton"):
        raise ConfigError(
            obs.source, "jacobian", f"'forward', or 'fd' with gauss-newton; got {jacobian!r}"
        )
    if max_evaluations is None:
        max_evaluations = 3 * max_iter + 10
    if max_evaluations < 1:
        raise ConfigError(obs.source, "max_evaluations", f"an integer >= 1, got {max_evaluations}")
    t0 = time.perf_counter()
    model = build_model(scene, obs, keys, checkpoint)
    keys = model.keys
    theta0 = np.asarray(model.theta0() if initial is None else initial, float)
    if np.any(theta0 <= 0.0):
        raise ConfigError(obs.source, "parameters", f"initial values must be > 0, got {theta0}")
    lo, hi = _log_bounds(keys, obs)
    history: list[dict] = []
    holder = {"model": model, "evals": 0}

    def make_jac(m):
        res = make_residuals(m, obs)

        def with_aux(z):
            r, stats = res(jnp.exp(z))
            return r, (r, dj.health(stats))

        fn = xla_options.jit(jax.jacfwd(with_aux, has_aux=True))

        def call(z):
            jz, (r, stats) = fn(z)
            return (r, jz), stats

        return call

    def make_res(m):
        res = make_residuals(m, obs)

        def call(z):
            r, stats = res(jnp.exp(z))
            return r, dj.health(stats)

        return xla_options.jit(call)

    def make_res_batch(m):
        res_b = make_batch_residuals(m, obs)

        def call(zs):
            r, stats = res_b(jnp.exp(zs))
            return r, dj.health(stats)

        return xla_options.jit(call)

    jac_of, res_of = dj.memo(make_jac), dj.memo(make_res)
    res_batch_of = dj.memo(make_res_batch)
    mesh = devs.batch_mesh(devices) if jacobian == "fd" else None

    def res_fn(z):
        r, m = dj.run(holder["model"], res_of, jnp.asarray(z))
        holder["model"] = m
        holder["evals"] += 1
        return np.asarray(r)

    def fd_jacobian(z):  # central differences in ln theta
        points = fd_points(z, fd_step)
        if mesh is None:
            return fd_columns(np.stack([res_fn(p) for p in points]), fd_step)
        r, m = dj.run(holder["model"], res_batch_of, devs.spread(points, mesh))
        holder["model"] = m
        holder["evals"] += len(points)
        return fd_columns(devs.unpad(np.asarray(r), len(points)), fd_step)

    def jac_fn(z):
        if jacobian == "fd":
            return res_fn(z), fd_jacobian(z)
        (r, jz), m = dj.run(holder["model"], jac_of, jnp.asarray(z))
        holder["model"] = m
        holder["evals"] += 1
        return np.asarray(r), np.asarray(jz)

    if method == "gauss-newton":
        z, r, jz, _, reason, iters = _gauss_newton(
            jac_fn,
            np.log(theta0),
            lo,
            hi,
            max_iter,
            tol,
            t0,
            history,
            (res_fn, fd_jacobian) if jacobian == "fd" else None,
            max_evaluations,
        )
    else:
        z, reason, iters = _lbfgs(
            holder, obs, np.log(theta0), lo, hi, max_iter, tol, t0, history, max_evaluations
        )
        r, jz = jac_fn(z)
    theta = np.exp(z)
    jac = jz / theta[None, :]  # dr/dtheta = dr/dz / theta
    f = 0.5 * float(r @ r)
    return CalibrationResult(
        keys=keys,
        method=method,
        initial=theta0,
        values=theta,
        misfit=f,
        gradient=jac.T @ r,
        jacobian=jac,
        std_error=_std_error(jac, f),
        history=history,
        iterations=iters,
        evaluations=holder["evals"],
        wall_s=time.perf_counter() - t0,
        converged=reason == "converged",
        jacobian_kind=jacobian,
        stop_reason=reason,
    )


def _lbfgs(holder, obs, z0, lo, hi, max_iter, tol, t0, history, max_evals):
    """scipy L-BFGS-B on z = ln theta with the reverse-mode gradient."""
    from scipy.optimize import minimize

    def make_grad(m):
        misfit = make_misfit(m, obs)

        def f_of_z(z):
            f, stats = misfit(jnp.exp(z))
            return f, dj.health(stats)

        fn = xla_options.jit(jax.value_and_grad(f_of_z, has_aux=True))

        def call(z):
            (f, stats), g = fn(z)
            return (f, g), stats

        return call

    grad_of = dj.memo(make_grad)

    def fun(z):
        (f, g), m = dj.run(holder["model"], grad_of, jnp.asarray(z))
        holder["model"] = m
        holder["evals"] += 1
        return float(f), np.asarray(g, float)

    f0, _ = fun(z0)
    history.append({"iteration": 0, "misfit": f0, "values": np.exp(z0).tolist(), "wall_s": 0.0})

    def callback(intermediate_result):
        history.append(
            {
                "iteration": len(history),
                "misfit": float(intermediate_result.fun),
                "values": np.exp(intermediate_result.x).tolist(),
                "wall_s": time.perf_counter() - t0,
            }
        )

    bounds = list(
        zip(np.where(np.isfinite(lo), lo, None), np.where(np.isfinite(hi), hi, None), strict=True)
    )
    res = minimize(
        fun,
        z0,
        jac=True,
        method="L-BFGS-B",
        bounds=bounds,
        callback=callback,
        options={"maxiter": max_iter, "maxfun": max_evals, "ftol": tol, "gtol": 1e-12},
    )
    if res.success:
        reason = "converged"
    else:
        reason = "evaluation cap" if res.nfev >= max_evals else "iteration cap"
    return np.asarray(res.x), reason, int(res.nit)
