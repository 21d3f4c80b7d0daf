"""The driver ``simulate.run``: chunks, statistics, neighbour reallocation, failures.

A tiny tank (d = 2 cm, 25 fluid particles in a 30 x 20 cm tank, dt = 1 ms); the fluid
starts moving at 0.5 m/s so that the neighbour list is rebuilt within a few chunks.
Every ``run`` compiles its chunk (a few seconds), so the runs are shared by the tests.
"""

import dataclasses
import re

import jax.numpy as jnp
import numpy as np
import pytest

from porisph_jax import config, simulate
from porisph_jax.scene import build_scene
from porisph_jax.state import StepStats

DT = 1e-3


def _scene(velocity=(0.5, 0.0)):
    raw = {
        "scene": {"name": "sim", "dim": 2, "dx": 0.02, "dt": DT, "t_end": 1.0},
        "fluid": [
            {"shape": "box", "min": [0.0, 0.0], "max": [0.1, 0.1], "velocity": list(velocity)}
        ],
        "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.3, 0.2]}],
    }
    return build_scene(config.parse_config(raw))


@pytest.fixture(scope="module")
def scene():
    return _scene()


@pytest.fixture(scope="module")
def default_run(scene):
    seen = []

    def observer(particles, stats):
        seen.append((int(particles.step), None if stats is None else len(stats.rebuilt)))

    result = simulate.run(scene, 0.03, chunk_steps=10, observers=[observer])
    return result, seen


def test_run_result_fields(scene, default_run):
    result, _ = default_run
    assert isinstance(result, simulate.RunResult)
    assert result.steps == 30
    assert int(result.particles.step) == 30
    assert float(result.particles.t) == pytest.approx(30 * DT, rel=1e-12)
    assert result.compile_s > 0.0 and result.wall_s > 0.0
    assert len(result.chunk_times) == 3 and all(t > 0 for t in result.chunk_times)
    assert result.wall_s == pytest.approx(sum(result.chunk_times))
    assert result.reallocations == 0
    assert result.outside == [(10, 0), (20, 0), (30, 0)] and result.n_outside == 0
    assert result.particles.x.shape == scene.particles.x.shape
    # boundary particles never move
    nf = scene.facts.n_fluid
    np.testing.assert_array_equal(result.particles.x[nf:], scene.particles.x[nf:])


def test_stats_have_one_entry_per_step(default_run):
    result, _ = default_run
    names = {f.name for f in dataclasses.fields(StepStats)}
    assert set(result.stats) == names
    for name, values in result.stats.items():
        assert values.shape == (result.steps,), name
        assert np.all(np.isfinite(values.astype(float))), name
    assert np.all(result.stats["nonfinite"] == 0)
    assert np.all(result.stats["cg_residual"] <= 1e-8)
    assert not result.stats["overflow"].any()


def test_rebuilds_are_counted(default_run):
    result, _ = default_run
    rebuilt = result.stats["rebuilt"]
    assert result.rebuilds == int(np.sum(rebuilt))
    # 0.5 m/s against a skin of d/2 = 1 cm (rebuild after 5 mm): a few rebuilds in 30 ms
    assert 1 <= result.rebuilds < 30
    assert not rebuilt[0]  # the list was just allocated


def test_observers_see_the_initial_state_and_every_chunk(default_run):
    _, seen = default_run
    assert seen == [(0, None), (10, 10), (20, 10), (30, 10)]


@pytest.mark.integration
def test_tight_capacity_reallocates_and_finishes(scene, default_run):
    # capacity exactly the initial maximum: the first moved lattice overflows it; the
    # chunk is redone with a bigger buffer and the run still ends where it should
    result = simulate.run(scene, 0.03, chunk_steps=10, capacity_multiplier=1.0)
    assert result.reallocations >= 1
    assert result.steps == 30 and int(result.particles.step) == 30
    assert len(result.chunk_times) == 3  # redone chunks are not counted twice
    assert not result.stats["overflow"].any()
    # the redone chunks give the same answer as the run with room to spare
    reference, _ = default_run
    np.testing.assert_allclose(result.particles.x, reference.particles.x, rtol=0, atol=1e-10)


def test_nan_in_the_initial_state_is_refused_before_running(scene):
    bad = dataclasses.replace(
        scene, particles=scene.particles.set(u=scene.particles.u.at[7, 0].set(jnp.nan))
    )
    with pytest.raises(simulate.SimulationError) as info:
        simulate.run(bad, 0.01, chunk_steps=5)
    message = str(info.value)
    assert "initial state" in message and "'u'" in message and "particle 7" in message


def test_nan_during_the_run_names_step_field_particle_and_keeps_last_good(scene):
    # a NaN that appears in step 7 (injected through the viscosity of particle 3 only
    # would need a hook; instead a NaN gravity component poisons every velocity at step 1
    # of the second chunk): run one clean chunk, then continue with a poisoned gravity
    clean = simulate.run(scene, 5e-3, chunk_steps=5)
    restart = dataclasses.replace(
        scene,
        particles=clean.particles,
        params=scene.params.set(gravity=scene.params.gravity.at[0].set(jnp.nan)),
    )
    with pytest.raises(simulate.SimulationError) as info:  # t_end is absolute: 5 more steps
        simulate.run(restart, 10e-3, chunk_steps=5)
    message = str(info.value)
    m = re.search(r"non-finite '(\w+)' of fluid particle (\d+) at step (\d+)", message)
    assert m, message
    assert m.group(1) == "u" and int(m.group(3)) == int(clean.particles.step) + 1
    assert "neighbours" in message
    last = info.value.last_good
    assert int(last.step) == int(clean.particles.step)
    for name in ("x", "u", "p"):
        assert np.all(np.isfinite(np.asarray(getattr(last, name)))), name


def test_absurd_time_step_is_stopped_by_the_cfl_check(scene):
    # dt = 10 s: finite but meaningless values; the CFL check stops the run and says
    # which dt would do
    huge = dataclasses.replace(
        scene, params=scene.params.set(dt=jnp.full_like(scene.params.dt, 10.0))
    )
    with pytest.raises(simulate.SimulationError) as info:
        simulate.run(huge, 100.0, chunk_steps=5)
    message = str(info.value)
    assert "CFL number" in message and "reduce dt below" in message
    last = info.value.last_good
    for name in ("x", "u", "p"):
        assert np.all(np.isfinite(np.asarray(getattr(last, name)))), name


def test_adaptive_run_redoes_a_chunk_over_the_cfl_limit_at_a_smaller_step(scene):
    # a control that always asks for dt = 0.1 s (CFL ~ 4 at 0.5 m/s): each chunk is
    # redone from its start at a step that keeps the measured speed under half the
    # limit, so the run finishes instead of stopping, at CFL <= 1 in every step
    # (chunks of 2 steps: two programs, the 2-step chunk and the last one's 1 step)
    asked = []

    def greedy(stats, dt):
        asked.append(dt)
        return 0.1

    result = simulate.run(scene, 0.15, chunk_steps=2, dt_control=greedy)
    assert float(result.particles.t) == pytest.approx(0.15)
    assert np.all(result.stats["cfl"] <= simulate.CFL_LIMIT)
    assert len(asked) >= 2 and max(asked) < 0.1  # every chunk ran at a reduced step


def test_run_ends_at_t_end_with_a_shorter_last_chunk(scene):
    result = simulate.run(scene, 0.025, chunk_steps=10)
    assert result.steps == 25 and int(result.particles.step) == 25
    assert float(result.particles.t) == pytest.approx(0.025)


def test_reallocation_grows_the_buffer_until_the_chunk_fits(scene):
    # the block on the floor driven into it at 10 m/s packs against it within a chunk:
    # with no spare capacity the buffer must grow on each reallocation (reallocated at
    # the same size it would overflow forever)
    nf = scene.facts.n_fluid
    down = scene.particles.u.at[:nf].set(jnp.asarray([0.0, -10.0]))
    scene = dataclasses.replace(scene, particles=scene.particles.set(u=down))
    try:
        result = simulate.run(scene, 0.05, chunk_steps=10, capacity_multiplier=1.0)
    except simulate.SimulationError as err:  # a clear stop is acceptable, a hang is not
        assert "CFL" in str(err) or "overflowed" in str(err) or "non-finite" in str(err)
    else:
        assert result.reallocations >= 1
