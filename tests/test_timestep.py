"""Time-step bounds: the formulas, the refusal of a fixed dt above them, the adaptive dt."""

import math

import numpy as np
import pytest

from porisph_jax import simulate, timestep
from porisph_jax.config import ConfigError, load_config, parse_config
from porisph_jax.scene import build_scene

G = 9.81


def _column(**scene):
    """A 0.1 x 0.2 m water column in a 0.3 x 0.3 m tank, d = 1 cm (200 fluid particles)."""
    return {
        "scene": {"name": "column", "dx": 0.01, "t_end": 1.0, **scene},
        "numerics": {"chunk": 10, "cg_rtol": 1e-6},
        "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.1, 0.2]}],
        "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.3, 0.3]}],
    }


def test_bounds_formulas():
    hk = 0.012
    assert timestep.cfl_bound(hk, 2.0, 0.2) == pytest.approx(0.2 * hk / 2.0)
    assert timestep.viscous_bound(hk, 1e-6) == pytest.approx(0.125 * hk**2 / 1e-6)
    assert math.isinf(timestep.cfl_bound(hk, 0.0)) and math.isinf(timestep.viscous_bound(hk, 0))
    assert math.isinf(timestep.drag_bound(1e4))  # semi-implicit drag: no bound
    b = timestep.stable_dt(hk, 2.0, 1e-6)
    assert b.criterion == "CFL" and b.dt == pytest.approx(1.2e-3)
    assert timestep.stable_dt(hk, 2.0, 1.0).criterion == "viscous"


def test_speed_estimate_free_fall_height_plus_initial_speed():
    x = np.array([[0.0, 0.1], [0.0, 0.5]])
    surface = np.array([[0.0, 0.0]])
    u, h = timestep.speed_estimate(x, np.zeros_like(x), surface, (0.0, -G))
    assert h == pytest.approx(0.5) and u == pytest.approx(math.sqrt(2 * G * 0.5))
    u0 = np.array([[3.0, 4.0], [0.0, 0.0]])
    u, _ = timestep.speed_estimate(x, u0, surface, (0.0, -G))
    assert u == pytest.approx(math.sqrt(2 * G * 0.5) + 5.0)
    u, h = timestep.speed_estimate(x, u0, surface, (0.0, 0.0))  # no gravity: u0 only
    assert (u, h) == (5.0, 0.0)
    u, h = timestep.speed_estimate(x, np.zeros_like(x), surface, (-G, 0.0))  # along -g
    assert h == pytest.approx(0.0)


def test_fixed_dt_above_the_cfl_bound_is_refused():
    # H = 0.195 m (particle centres above the floor): U = sqrt(2 g H) = 1.956 m/s,
    # bound 0.2 x 0.012 / 1.956 = 1.227 ms
    bound = 0.2 * 0.012 / math.sqrt(2 * G * 0.195)
    build_scene(parse_config(_column(dt=1.2e-3)))  # just below: accepted
    with pytest.raises(ConfigError) as info:
        build_scene(parse_config(_column(dt=1.3e-3), source="col.toml"))
    msg = str(info.value)
    assert info.value.source == "col.toml" and info.value.path == "scene.dt"
    assert "0.0013 is not allowed" in msg and f"<= {bound:.4g} s" in msg
    assert "CFL bound" in msg and "H = 0.195 m" in msg
    assert "lower scene.dt" in msg and "numerics.adaptive_dt = true" in msg


def test_initial_velocity_and_viscosity_tighten_the_bound():
    raw = _column(dt=1e-3)
    raw["fluid"][0]["velocity"] = [2.0, 0.0]
    with pytest.raises(ConfigError, match="CFL bound"):
        build_scene(parse_config(raw))
    raw = _column(dt=1e-3)
    raw["physics"] = {"nu": 0.1}  # 0.125 hk^2 / nu = 0.18 ms
    with pytest.raises(ConfigError, match=r"<= 0.00018 s, the viscous bound"):
        build_scene(parse_config(raw))


def test_adaptive_scene_starts_at_the_bound_and_skips_the_check():
    scene = build_scene(parse_config(_column(dt=5e-3) | {"numerics": {"adaptive_dt": True}}))
    assert float(scene.params.dt) == pytest.approx(0.2 * 0.012 / math.sqrt(2 * G * 0.195))
    scene = build_scene(parse_config(_column(dt=1e-4) | {"numerics": {"adaptive_dt": True}}))
    assert float(scene.params.dt) == pytest.approx(1e-4)  # dt_max caps it


def test_adapted_dt_follows_the_speed():
    hk, nu = 0.012, 1e-6
    slow = timestep.adapted_dt(0.1, 0.01, hk, nu, G, 0.2, dt_max=1.0)
    fast = timestep.adapted_dt(2.0, 0.01, hk, nu, G, 0.2, dt_max=1.0)
    assert slow == pytest.approx(0.2 * hk / (0.1 + G * 0.01))
    assert fast == pytest.approx(0.2 * hk / (2.0 + G * 0.01)) and fast < slow
    assert timestep.adapted_dt(0.0, 0.0, hk, nu, 0.0, 0.2, dt_max=2e-3) == 2e-3
    assert timestep.adapted_dt(1.0, 0.0, hk, 1.0, 0.0, 0.2) == pytest.approx(0.125 * hk**2)


@pytest.mark.parametrize(
    "path", ["porisph_jax/cases/dam_break.toml", "porisph_jax/cases/hydrostatic_3d.toml"]
)
def test_bundled_configs_pass_the_dt_check(path):
    from porisph_jax.scene import generate

    cfg = load_config(path)
    ps, _ = generate(cfg)
    nf = ps.n_fluid
    surface = ps.x[nf:] + ps.dist[:, None] * ps.normal
    bound = timestep.check_fixed_dt(cfg, ps.x[:nf], ps.u[:nf], surface)
    assert cfg.scene.dt <= bound


@pytest.mark.integration
def test_adaptive_run_reacts_to_the_speed():
    """A collapsing column: dt starts at the a priori bound, then each chunk's dt is
    ``adapted_dt`` of the previous chunk's measured speed; the run ends at t_end."""
    cfg = parse_config(
        _column(dt=4e-3, t_end=0.07) | {"numerics": {"adaptive_dt": True, "chunk": 10}}
    )
    scene = build_scene(cfg)
    seen = []  # (t, step, max_speed of the chunk)
    result = simulate.run(
        scene,
        cfg.scene.t_end,
        chunk_steps=10,
        dt_control=timestep.dt_control(cfg),
        observers=[
            lambda p, s: seen.append(
                (float(p.t), int(p.step), None if s is None else float(np.max(s.max_speed)))
            )
        ],
    )
    t = np.array([s[0] for s in seen])
    steps = np.array([s[1] for s in seen])
    dts = np.diff(t) / np.diff(steps)
    assert dts[0] == pytest.approx(float(scene.params.dt))
    for k in range(1, len(dts) - 1):  # the last chunk is shrunk to end at t_end
        prev_dt, speed = dts[k - 1], seen[k][2]
        want = timestep.adapted_dt(speed, 10 * prev_dt, 0.012, 1e-6, G, 0.2, dt_max=4e-3)
        assert dts[k] == pytest.approx(want, rel=1e-9)
    assert float(result.particles.t) == pytest.approx(0.07, rel=1e-12)
    assert len(np.unique(np.round(dts, 12))) >= 3  # dt changed between chunks
    # the measured Courant number stays bounded: 0.2 is aimed at from the previous
    # chunk's speed, and the collapse accelerates the front within a 10-step chunk
    assert np.max(result.stats["cfl"]) < 0.4
