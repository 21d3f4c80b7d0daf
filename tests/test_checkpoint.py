"""Checkpoints and restarts (porisph_jax.checkpoint, job.run_config(restart=), the CLI).

A small water column (d = 2 cm, 80 fluid and 123 wall particles in a 30 x 20 cm tank,
dt = 1 ms) moving at 0.5 m/s so that the neighbour list is rebuilt before and after the
restart point: 40 steps in chunks of 10, stopped at step 20 and restarted, must give the
uninterrupted run's particles bit for bit. Runs compile their chunk (seconds each), so
they are shared through module fixtures.
"""

import dataclasses
import json
import shutil
import xml.etree.ElementTree as ET

import h5py
import jax.numpy as jnp
import numpy as np
import pytest

from porisph_jax import checkpoint, cli, config, io, job, simulate
from porisph_jax.scene import build_scene

DT = 1e-3
N_STEPS, CHUNK = 40, 10


def _raw(**scene):
    return {
        "scene": {
            "name": "ckpt",
            "dim": 2,
            "dx": 0.02,
            "dt": DT,
            "t_end": N_STEPS * DT,
            "output_every": CHUNK * DT,
            **scene,
        },
        "numerics": {"chunk": CHUNK},
        "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.16], "velocity": [0.5, 0.0]}],
        "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.3, 0.2]}],
    }


def _toml(path, raw):
    """Write a (flat enough) config dict as TOML for the CLI."""

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines = []
    for section in ("scene", "numerics"):
        lines.append(f"[{section}]")
        lines += [f"{k} = {value(v)}" for k, v in raw[section].items()]
    for section in ("fluid", "wall"):
        for item in raw[section]:
            lines.append(f"[[{section}]]")
            lines += [f"{k} = {value(v)}" for k, v in item.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def cfg():
    return config.parse_config(_raw())


@pytest.fixture(scope="module")
def scene(cfg):
    return build_scene(cfg)


@pytest.fixture(scope="module")
def full(scene):
    return simulate.run(scene, N_STEPS * DT, chunk_steps=CHUNK)


@pytest.fixture(scope="module")
def half(scene):
    return simulate.run(scene, N_STEPS // 2 * DT, chunk_steps=CHUNK)


def test_restart_from_a_checkpoint_is_bit_exact(tmp_path, scene, full, half):
    path = checkpoint.save(tmp_path / "c.h5", half.carry, scene, chunk_steps=CHUNK)
    carry = checkpoint.load(path, scene)
    assert int(carry.particles.step) == N_STEPS // 2
    rest = simulate.run(scene, N_STEPS * DT, chunk_steps=CHUNK, start=carry)
    assert rest.steps == N_STEPS // 2 and int(rest.particles.step) == N_STEPS
    # the neighbour list is rebuilt on both sides of the restart point
    rebuilt = np.flatnonzero(full.stats["rebuilt"]) + 1
    assert (rebuilt < N_STEPS // 2).any() and (rebuilt > N_STEPS // 2).any()
    np.testing.assert_array_equal(rest.stats["rebuilt"], full.stats["rebuilt"][N_STEPS // 2 :])
    for name in ("x", "u", "p", "t", "step"):
        a = np.asarray(getattr(full.particles, name))
        b = np.asarray(getattr(rest.particles, name))
        assert a.dtype == b.dtype == (np.int32 if name == "step" else np.float64), name
        assert np.array_equal(a, b), f"{name}: max |diff| {np.max(np.abs(a - b))}"


def test_checkpoint_round_trip_keeps_every_field(tmp_path, scene, half):
    path = checkpoint.save(tmp_path / "c.h5", half.carry, scene, chunk_steps=CHUNK)
    ckpt = checkpoint.read(path)
    for name in checkpoint.PARTICLE_FIELDS:
        want = np.asarray(getattr(half.particles, name))
        assert ckpt.particles[name].dtype == want.dtype, name
        np.testing.assert_array_equal(ckpt.particles[name], want, err_msg=name)
    nbrs = half.carry.nbrs
    np.testing.assert_array_equal(ckpt.idx, np.asarray(nbrs.idx))
    np.testing.assert_array_equal(ckpt.reference_position, np.asarray(nbrs.reference_position))
    assert ckpt.max_occupancy == nbrs.max_occupancy
    assert ckpt.cell_list_capacity == nbrs.cell_list_capacity
    assert (ckpt.step, ckpt.chunk_steps, ckpt.reason, ckpt.dtype) == (
        20,
        CHUNK,
        "output",
        "float64",
    )
    assert ckpt.t == pytest.approx(20 * DT)
    assert not list(tmp_path.glob("*.tmp"))  # written through a temporary file


@pytest.mark.integration
def test_job_restart_continues_the_output_series(tmp_path, cfg, full):
    out = tmp_path / "run"
    first = job.run_config(cfg.replace(t_end=N_STEPS // 2 * DT), out, progress=False)
    assert first["restart"] is None and first["status"] == "finished"
    assert first["checkpoint"]["writes"] == 3  # steps 10, 20 and the end
    ckpt_path = out / checkpoint.FILE_NAME
    assert checkpoint.read(ckpt_path).reason == "end"
    saved = shutil.copy(ckpt_path, tmp_path / "step20.h5")

    summary = job.run_config(cfg, out, progress=False, restart=ckpt_path)
    assert summary["restart"]["step"] == N_STEPS // 2 and summary["restart"]["reason"] == "end"
    assert summary["solver"]["steps"] == N_STEPS // 2
    frames = io.read_frames(out, "ckpt")
    assert [s for _, s, _ in frames] == [0, 10, 20, 30, 40]
    assert len(ET.parse(out / "ckpt.xdmf").findall("Domain/Grid/Grid")) == 5
    for name in ("x", "u", "p"):
        assert np.array_equal(frames[-1][2][name], np.asarray(getattr(full.particles, name)))
    final = checkpoint.read(ckpt_path)
    assert final.step == N_STEPS
    assert np.array_equal(final.particles["x"], np.asarray(full.particles.x))

    # restarting again from step 20 drops the later frames and writes them once more
    again = job.run_config(cfg, out, progress=False, restart=saved)
    assert again["frames"] == 5 and again["restart"]["step"] == 20
    assert [s for _, s, _ in io.read_frames(out, "ckpt")] == [0, 10, 20, 30, 40]
    assert io.read_summary(out)["restart"]["checkpoint"] == str(saved)
    # so does the free-surface profile: each frame's columns once
    steps, rows = np.unique(io.read_csv(out / "surface_profile.csv")["step"], return_counts=True)
    assert steps.tolist() == [0, 10, 20, 30, 40] and len(set(rows.tolist())) == 1


def _other_scene(scene):
    raw = _raw()
    raw["fluid"][0]["max"] = [0.2, 0.14]
    return build_scene(config.parse_config(raw))


def test_checkpoint_of_another_scene_is_refused(tmp_path, scene, half):
    path = checkpoint.save(tmp_path / "c.h5", half.carry, scene, chunk_steps=CHUNK)
    with pytest.raises(checkpoint.CheckpointError) as info:
        checkpoint.load(path, _other_scene(scene))
    message = str(info.value)
    assert str(path) in message and "another scene" in message
    assert "facts.n_fluid: checkpoint 80, this scene 70" in message
    viscous = dataclasses.replace(scene, params=scene.params.set(nu=jnp.asarray(2e-6)))
    with pytest.raises(checkpoint.CheckpointError, match=r"params\.nu: checkpoint 1e-06"):
        checkpoint.load(path, viscous)
    moved = dataclasses.replace(scene, particles=scene.particles.set(x=scene.particles.x + 1e-9))
    with pytest.raises(checkpoint.CheckpointError, match="initial particles arrays differ"):
        checkpoint.load(path, moved)


def test_cli_refuses_a_checkpoint_of_another_scene(tmp_path, capsys, scene, half):
    path = checkpoint.save(tmp_path / "c.h5", half.carry, scene, chunk_steps=CHUNK)
    raw = _raw()
    raw["fluid"][0]["max"] = [0.2, 0.14]
    toml = _toml(tmp_path / "other.toml", raw)
    code = cli.main(["run", str(toml), "--out", str(tmp_path / "o"), "--restart", str(path)])
    err = capsys.readouterr().err
    assert code == 2
    assert "Traceback" not in err and str(path) in err and "facts.n_fluid" in err


def test_restart_past_t_end_is_refused(tmp_path, cfg, scene, half):
    path = checkpoint.save(tmp_path / "c.h5", half.carry, scene, chunk_steps=CHUNK)
    with pytest.raises(checkpoint.CheckpointError, match="raise t_end"):
        job.run_config(cfg.replace(t_end=0.015), tmp_path / "o", progress=False, restart=path)


def test_truncated_or_corrupt_checkpoint_is_a_clear_error(tmp_path, scene, half):
    path = checkpoint.save(tmp_path / "c.h5", half.carry, scene, chunk_steps=CHUNK)
    data = path.read_bytes()

    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(checkpoint.CheckpointError, match="truncated or corrupt") as info:
        checkpoint.read(truncated)
    assert str(truncated) in str(info.value)

    # flip bytes inside the stored positions: HDF5 still opens, the checksum does not match
    x = np.asarray(half.particles.x).tobytes()
    at = data.find(x[:64])
    assert at > 0
    corrupt = tmp_path / "corrupt.h5"
    corrupt.write_bytes(data[:at] + bytes(b ^ 0xFF for b in data[at : at + 8]) + data[at + 8 :])
    with pytest.raises(checkpoint.CheckpointError, match="checksum"):
        checkpoint.read(corrupt)

    with pytest.raises(checkpoint.CheckpointError, match="no such checkpoint"):
        checkpoint.read(tmp_path / "missing.h5")
    other = tmp_path / "frame.h5"
    with h5py.File(other, "w") as f:
        f.create_dataset("x", data=np.zeros(3))
    with pytest.raises(checkpoint.CheckpointError, match="not a porisph checkpoint"):
        checkpoint.read(other)


def test_failure_carries_the_last_good_state_into_a_checkpoint(tmp_path, scene, half):
    # a NaN gravity poisons every velocity in the first step after step 20
    poisoned = dataclasses.replace(
        scene, params=scene.params.set(gravity=scene.params.gravity.at[0].set(jnp.nan))
    )
    with pytest.raises(simulate.SimulationError) as info:
        simulate.run(poisoned, N_STEPS * DT, chunk_steps=CHUNK, start=half.carry)
    carry = info.value.carry
    assert int(carry.particles.step) == N_STEPS // 2
    path = checkpoint.save(
        tmp_path / "c.h5",
        carry,
        poisoned,
        chunk_steps=CHUNK,
        reason="failure",
        message=str(info.value),
    )
    ckpt = checkpoint.read(path)
    assert ckpt.reason == "failure" and "non-finite" in ckpt.message
    restored = checkpoint.restore(ckpt, poisoned)
    for name in ("x", "u", "p"):
        assert np.array_equal(getattr(restored.particles, name), getattr(half.particles, name))


@pytest.mark.integration
def test_cli_run_that_fails_saves_a_loadable_checkpoint(tmp_path, capsys, monkeypatch):
    # 30 m/s: the CFL number passes 1 in the first step; the last good state is step 0.
    # The a-priori time-step check (tests/test_timestep.py) would refuse this scene
    # before it runs: it is switched off here to reach the failure during the run.
    from porisph_jax import timestep

    monkeypatch.setattr(timestep, "initial_dt", lambda cfg, *args: cfg.scene.dt)
    raw = _raw()
    raw["fluid"][0]["velocity"] = [0.0, -30.0]
    toml = _toml(tmp_path / "fast.toml", raw)
    out = tmp_path / "o"
    code = cli.main(["run", str(toml), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err
    assert "CFL number" in err and "--restart" in err and str(out / "checkpoint.h5") in err
    summary = io.read_summary(out)
    assert summary["status"] == "failed" and summary["checkpoint"]["step"] == 0
    fast = build_scene(config.load_config(toml), check_dt=False)
    carry = checkpoint.load(out / "checkpoint.h5", fast)
    assert checkpoint.read(out / "checkpoint.h5").reason == "failure"
    np.testing.assert_array_equal(carry.particles.u, fast.particles.u)


@pytest.mark.integration
def test_particles_leaving_the_domain_are_counted(tmp_path, monkeypatch):
    # a lone particle shot up at 10 m/s out of a tank without a lid: it leaves the
    # neighbour box (top 8 cm above the rim) after about 11 steps (the a-priori
    # time-step check, which would refuse 10 m/s at this dt, is switched off)
    from porisph_jax import timestep

    monkeypatch.setattr(timestep, "initial_dt", lambda cfg, *args: cfg.scene.dt)
    raw = _raw(t_end=20 * DT)
    raw["fluid"].append(
        {"shape": "box", "min": [0.24, 0.16], "max": [0.26, 0.18], "velocity": [0.0, 10.0]}
    )
    cfg = config.parse_config(raw)
    summary = job.run_config(cfg, tmp_path, progress=False)
    lone = summary["n_fluid"] - 1
    assert summary["left_domain"] == {
        "count": 1,
        "max_per_chunk": 1,
        "first_step": 20,
        "particles": [lone],
    }
    assert io.read_summary(tmp_path)["left_domain"]["particles"] == [lone]


def test_checkpoint_of_another_dtype_names_the_dtype(tmp_path, scene, half):
    path = checkpoint.save(tmp_path / "c.h5", half.carry, scene, chunk_steps=CHUNK)
    single = build_scene(config.parse_config(_raw(dtype="float32")))
    with pytest.raises(checkpoint.CheckpointError) as info:
        checkpoint.load(path, single)
    assert "dtype: checkpoint float64, this scene float32" in str(info.value)
    assert "params" not in str(info.value)  # not every array that follows from the dtype
