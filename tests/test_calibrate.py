"""Differentiable runs and calibration.

Derivatives are checked against central finite differences (float64, CG tolerance
1e-12) and against the closed-form terminal Darcy velocity; forward and reverse mode
against each other; the twin calibration against the truth that made its observations.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from porisph_jax import calibrate as cal
from porisph_jax import cases, cli
from porisph_jax import differentiable as dj
from porisph_jax.cases.forchheimer_column import coefficients, terminal_velocity
from porisph_jax.config import ConfigError, load_config
from porisph_jax.scene import build_scene

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
DRAINAGE = ROOT / "examples" / "calibration" / "drainage.toml"
KEYS = ("porous[0].alpha_factor", "porous[0].beta_factor")
G = 9.81


def column_config(d50=0.0025, dt=5e-4, t_end=0.1):
    """The periodic Forchheimer column, coarse (d = 20 mm: 36 particles at eps0 = 0.4), with a grain
    size where the linear and the quadratic drag are of the same size."""
    cfg = cases.load_case("forchheimer_column")
    return cfg.override(
        {
            "scene.dx": 0.02,
            "scene.dt": dt,
            "scene.t_end": t_end,
            "porous[0].d50": d50,
            "numerics.cg_rtol": 1e-12,
        }
    )


@pytest.fixture(scope="module")
def column():
    cfg = column_config()
    return cfg, build_scene(cfg)


def value_and_jacfwd(f):
    """One compiled function giving f and its forward-mode Jacobian (the finite
    differences reuse it: one compilation instead of two)."""
    return jax.jit(jax.jacfwd(lambda th: (lambda v: (v, v))(f(th)), has_aux=True))


def central_fd(f, theta, rel=1e-5):
    theta = np.asarray(theta, float)
    out = []
    for k in range(len(theta)):
        h = rel * theta[k]
        e = np.zeros_like(theta)
        e[k] = h
        out.append((np.asarray(f(theta + e)) - np.asarray(f(theta - e))) / (2 * h))
    return np.stack(out, axis=-1)


@pytest.fixture(scope="module")
def column_velocity(column):
    """The column's Darcy velocity after 200 steps (a probe every 50) as a function of
    the (alpha, beta) factors, and one compiled function giving it with its forward-mode
    Jacobian."""
    _, scene = column
    model = dj.Model(scene, KEYS, n_steps=200, every=50, probes=(dj.Probe("velocity"),))
    u_end = lambda th: model.outputs(th).records[-1, 0]  # noqa: E731
    return u_end, value_and_jacfwd(u_end)


def test_terminal_velocity_gradient_column(column, column_velocity):
    """d(terminal Darcy velocity)/d(alpha, beta factors) of the periodic Forchheimer
    column: forward mode against central FD and the closed form U_inf(a, b)."""
    cfg, _ = column
    _, fj = column_velocity
    theta = np.array([1.0, 1.0])
    fwd, u_end = (np.asarray(v) for v in fj(jnp.asarray(theta)))
    fd = central_fd(lambda th: fj(jnp.asarray(th))[1], theta)
    assert np.max(np.abs(fwd - fd) / np.abs(fd)) <= 1e-3
    # the closed form: U_inf(a, b), a and b proportional to the two factors
    mat = cfg.porous[0]
    _, a, b = coefficients(mat.eps0, mat.d50, cfg.physics.nu, cfg.physics.cm)
    s = math.sqrt(a * a + 4 * b * G)
    u_inf = terminal_velocity(a, b, G)
    analytic = np.array([a * (-1 + a / s) / (2 * b), b * ((G / s) / b - u_inf / b)])
    assert abs(float(u_end) - u_inf) / u_inf < 1e-3
    assert np.max(np.abs(fwd - analytic) / np.abs(analytic)) < 5e-3


@pytest.mark.integration
def test_forward_equals_reverse_column(column_velocity):
    """jax.jacfwd and jax.grad (checkpoint per chunk) of the column's velocity."""
    u_end, fj = column_velocity
    theta = jnp.ones(2)
    fwd = np.asarray(fj(theta)[0])
    rev = np.asarray(jax.jit(jax.grad(u_end))(theta))
    assert np.all(np.abs(fwd) > 0)
    assert np.max(np.abs(fwd - rev) / np.abs(fwd)) <= 1e-6


def drainage_setup(n_steps=40):
    """The short drainage and observations of level, velocity and pressure (made-up
    values: any misfit will do for a derivative check)."""
    cfg = load_config(DRAINAGE).override({"numerics.cg_rtol": 1e-12})
    scene = build_scene(cfg)
    times = tuple(np.round(np.arange(1, n_steps // 10 + 1) * 0.01, 6))
    n = len(times)
    obs = cal.Observations(
        (
            cal.Series("level", times, (0.21,) * n, (0.1,), 0.01),
            cal.Series("velocity", times, (0.1,) * n, (), 0.01),
            cal.Series("pressure", times, (50.0,) * n, (0.1, 0.26), 100.0),
        ),
        KEYS,
        every=10,
        t_end=n_steps * 1e-3,
    )
    return scene, obs


@pytest.mark.slow
def test_drainage_misfit_gradient_forward_vs_fd():
    """d(misfit)/d(alpha, beta factors) of a short porous drainage (walls, free surface,
    porosity from markers, neighbour rebuilds): forward mode against central FD."""
    scene, obs = drainage_setup()
    model = cal.build_model(scene, obs)
    misfit = cal.make_misfit(model, obs)
    fj = value_and_jacfwd(lambda th: misfit(th)[0])
    theta = np.array([1.0, 1.0])
    fwd = np.asarray(fj(jnp.asarray(theta))[0])
    fd = central_fd(lambda th: fj(jnp.asarray(th))[1], theta)
    assert np.all(np.abs(fd) > 0)
    assert np.max(np.abs(fwd - fd) / np.abs(fd)) <= 1e-3
    out = jax.jit(model.outputs)(jnp.asarray(theta))
    dj.check(out.stats)
    assert int(np.sum(out.stats.rebuilt)) > 0  # the derivative went through rebuilds
    assert int(np.max(out.stats.n_surface)) > 0


@pytest.mark.slow
def test_drainage_misfit_forward_vs_reverse():
    scene, obs = drainage_setup()
    model = cal.build_model(scene, obs)
    misfit = cal.make_misfit(model, obs)
    theta = jnp.asarray([1.0, 1.0])
    fwd = np.asarray(jax.jit(jax.jacfwd(lambda th: misfit(th)[0]))(theta))
    rev = np.asarray(jax.jit(jax.grad(lambda th: misfit(th)[0]))(theta))
    assert np.max(np.abs(fwd - rev) / np.abs(fwd)) <= 1e-6


@pytest.mark.slow
def test_checkpoint_modes_agree(column):
    """Reverse mode with a checkpoint per chunk, per step or none gives one gradient."""
    _, scene = column
    grads = []
    for mode in dj.CHECKPOINTS:
        model = dj.Model(scene, KEYS, 20, 5, (dj.Probe("velocity"),), checkpoint=mode)
        grads.append(
            np.asarray(jax.grad(lambda th, m=model: m.outputs(th).records[-1, 0])(jnp.ones(2)))
        )
    assert np.all(np.abs(grads[0]) > 0)
    for g in grads[1:]:
        np.testing.assert_allclose(g, grads[0], rtol=1e-10)


def twin_observations(scene, every=5, truth=(1.3, 0.7)):
    times = tuple(np.round(np.arange(1, 11) * 0.005, 6))
    template = cal.Observations(
        (cal.Series("velocity", times, (0.0,) * len(times), (), 0.01),), KEYS, every=every
    )
    return cal.synthetic_observations(scene, template, dict(zip(KEYS, truth, strict=True)))


@pytest.fixture(scope="module")
def twin(column):
    """The column and its twin observations (made with the factors 1.3, 0.7)."""
    _, scene = column
    return scene, twin_observations(scene)


@pytest.mark.parametrize("method", ["gauss-newton", pytest.param("lbfgs", marks=pytest.mark.slow)])
def test_twin_calibration_recovers_truth(twin, method):
    """Observations made with alpha, beta factors (1.3, 0.7); the fit from (1, 1)."""
    scene, obs = twin
    res = cal.calibrate(scene, obs, method=method, max_iter=30)
    np.testing.assert_allclose(res.values, [1.3, 0.7], rtol=0.02)
    assert res.history[0]["misfit"] > 1e3 * res.misfit
    assert res.jacobian.shape == (10, 2) and np.all(np.isfinite(res.std_error))


def test_twin_calibration_with_the_difference_jacobian(twin):
    """Gauss-Newton on the central-difference Jacobian (jacobian="fd") recovers the twin
    truth too, and its Jacobian at the fit agrees with forward mode's (the column's
    residuals are smooth in ln theta: a step of 1e-3 differs by its O(h^2) only)."""
    scene, obs = twin
    res = cal.calibrate(scene, obs, max_iter=30, jacobian="fd", fd_step=1e-3)
    np.testing.assert_allclose(res.values, [1.3, 0.7], rtol=0.02)
    assert res.history[0]["misfit"] > 1e3 * res.misfit
    exact = cal.calibrate(scene, obs, initial=res.values, max_iter=0)
    np.testing.assert_allclose(res.jacobian, exact.jacobian, rtol=1e-3, atol=1e-6)
    with pytest.raises(ConfigError, match="jacobian"):
        cal.calibrate(scene, obs, method="lbfgs", jacobian="fd")
    with pytest.raises(ConfigError, match="max_evaluations.*>= 1, got 0"):
        cal.calibrate(scene, obs, max_evaluations=0)


@pytest.mark.slow
def test_bounds_are_respected(twin):
    scene, obs = twin
    obs = cal.Observations(
        obs.series, obs.parameters, {"porous[0].alpha_factor": (0.5, 1.1)}, obs.every
    )
    res = cal.calibrate(scene, obs, max_iter=10)
    assert 0.5 <= res.values[0] <= 1.1 + 1e-12


def test_traced_keys_and_errors(column):
    _, scene = column
    p = dj.set_param(scene.params, "porous[0].beta_factor", 0.7)
    assert float(dj.get_param(p, "porous[0].beta_factor")) == 0.7
    assert float(dj.get_param(dj.set_param(p, "physics.nu", 2e-6), "physics.nu")) == 2e-6
    with pytest.raises(ConfigError, match=r"porous\[0\]\.alpha.*Du Plessis"):
        dj.check_key(scene.params, "porous[0].alpha")
    with pytest.raises(ConfigError, match=r"porous\[3\]\.d50.*1 porous material"):
        dj.check_key(scene.params, "porous[3].d50")
    with pytest.raises(ConfigError, match="scene.dx.*not a traced"):
        dj.check_key(scene.params, "scene.dx")


@pytest.mark.parametrize(
    "raw, path",
    [
        ({"series": [{"kind": "height", "times": [0.1], "values": [1.0]}]}, "series[0].kind"),
        ({"series": [{"kind": "level", "times": [0.1, 0.2], "values": [1.0]}]}, "series[0].values"),
        (
            {"series": [{"kind": "volume", "at": [1], "times": [0.1], "values": [1.0]}]},
            "series[0].at",
        ),
        ({"profile": [{"time": 0.1, "x": [0.1]}]}, "profile[0].level"),
        ({"series": []}, "series"),
        ({"serie": []}, "serie"),
        (
            {
                "parameters": ["scene.dx"],
                "series": [{"kind": "velocity", "times": [0.1], "values": [0.1]}],
            },
            "parameters",
        ),
    ],
)
def test_observation_errors_name_the_key(raw, path):
    with pytest.raises(ConfigError) as err:
        cal.parse_observations(raw, "obs.toml")
    assert err.value.path == path


def test_observation_file_round_trip(tmp_path):
    obs = cal.parse_observations(
        {
            "parameters": list(KEYS),
            "series": [{"kind": "discharge", "at": [0, 0.1], "times": [0.1], "values": [1e-3]}],
            "profile": [{"time": 0.2, "x": [0.05, 0.15], "level": [0.2, 0.21]}],
        }
    )
    cal.write_observations(obs, tmp_path / "obs.toml")
    back = cal.load_observations(tmp_path / "obs.toml")
    assert back.series == obs.series and back.parameters == obs.parameters


@pytest.mark.integration
def test_cli_calibrate(tmp_path, capsys):
    """``porisph calibrate CONFIG OBS`` on the bundled column at d = 40 mm (a twin)."""
    cfg_path = cases.config_path("forchheimer_column")
    cfg = load_config(cfg_path).override({"scene.dx": 0.04, "scene.dt": 2e-3})
    scene = build_scene(cfg)
    times = tuple(np.round(np.arange(1, 9) * 0.01, 6))
    template = cal.Observations(
        (cal.Series("velocity", times, (0.0,) * len(times), (), 0.01),), KEYS, every=5
    )
    obs = cal.synthetic_observations(scene, template, dict(zip(KEYS, (1.2, 0.8), strict=True)))
    cal.write_observations(obs, tmp_path / "obs.toml")
    toml = tmp_path / "column.toml"
    toml.write_text(
        cfg_path.read_text()
        .replace("dx = 0.01 ", "dx = 0.04 ")
        .replace("dt = 1.0e-3", "dt = 2.0e-3")
    )
    rc = cli.main(
        ["calibrate", str(toml), str(tmp_path / "obs.toml"), "--json", str(tmp_path / "c.json")]
    )
    assert rc == 0
    rec = __import__("json").loads((tmp_path / "c.json").read_text())
    fitted = [rec["parameters"][k]["fitted"] for k in KEYS]
    np.testing.assert_allclose(fitted, [1.2, 0.8], rtol=0.02)
    assert "misfit" in capsys.readouterr().out


def test_cli_calibrate_bad_input(tmp_path, capsys):
    obs = tmp_path / "obs.toml"
    obs.write_text('[[series]]\nkind = "level"\ntimes = [0.1]\nvalues = [0.2]\nat = [0.1]\n')
    cfg = str(cases.config_path("forchheimer_column"))
    # --fit is checked on the built scene: built at the column fixture's d = 20 mm
    assert cli.main(["calibrate", cfg, str(obs), "--fit", "scene.dx", "--dx", "0.02"]) == 2
    assert "scene.dx" in capsys.readouterr().err
    assert cli.main(["calibrate", cfg, str(tmp_path / "missing.toml")]) == 2
    assert "missing.toml" in capsys.readouterr().err
    obs.write_text('[[series]]\nkind = "level"\ntimes = [0.1]\n')
    assert cli.main(["calibrate", cfg, str(obs)]) == 2
    assert "series[0].values" in capsys.readouterr().err


def _ascending(z):
    """r(z) = z - 1 with the Jacobian's sign wrong: every Gauss-Newton step goes uphill."""
    return z - 1.0, -np.ones((1, 1))


def test_refused_steps_are_capped_and_reported():
    """A model no damped step improves: Levenberg-Marquardt refuses every trial. With an
    evaluation cap it stops at the cap (each refused trial is a run); without one, once
    lambda passes 1e8; neither is reported as converged, and the point is unchanged."""
    inf = np.array([np.inf])
    args = (np.array([3.0]), -inf, inf, 20, 1e-8, 0.0)
    z, _, _, evals, reason, it = cal._gauss_newton(_ascending, *args, [], None, 5)
    assert (evals, reason, it) == (5, "evaluation cap", 0) and z[0] == 3.0
    z, _, _, evals, reason, it = cal._gauss_newton(_ascending, *args, [])
    assert reason == "no descent" and it == 0 and z[0] == 3.0
    assert evals == 1 + int(np.ceil(np.log(1e8 / 1e-3) / np.log(4.0)))  # lambda *= 4 from 1e-3
    assert set(cal.STOP_REASONS) == {"converged", "no descent", "iteration cap", "evaluation cap"}


def test_a_well_posed_model_converges_and_says_so():
    inf = np.array([np.inf])
    z, _, _, evals, reason, it = cal._gauss_newton(
        lambda z: (z - 1.0, np.ones((1, 1))), np.array([3.0]), -inf, inf, 20, 1e-8, 0.0, []
    )
    assert reason == "converged" and abs(z[0] - 1.0) < 1e-6 and evals == it + 1
