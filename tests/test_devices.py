"""Batches over devices: padding and placement; a sweep and a difference Jacobian spread
over four host devices give the one-device answers."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from jax.sharding import Mesh, PartitionSpec

from porisph_jax import devices as devs

ROOT = Path(__file__).resolve().parents[1]


def test_padded_size():
    assert [devs.padded_size(b, 4) for b in (1, 3, 4, 5, 8)] == [4, 4, 4, 8, 8]
    assert devs.padded_size(3, 1) == 3
    assert devs.padded_size(0, 4) == 4
    with pytest.raises(ValueError, match="n >= 1"):
        devs.padded_size(3, 0)


def test_pad_rows_repeats_the_last_row():
    rows = np.arange(6.0).reshape(3, 2)
    padded = devs.pad_rows(rows, 4)
    assert padded.shape == (4, 2)
    np.testing.assert_array_equal(padded[:3], rows)
    np.testing.assert_array_equal(padded[3], rows[2])
    assert devs.pad_rows(rows, 3) is rows
    assert devs.pad_rows(rows, 1) is rows
    np.testing.assert_array_equal(devs.pad_rows(rows, 2)[3], rows[2])
    with pytest.raises(ValueError, match="at least one row"):
        devs.pad_rows(np.zeros((0, 2)), 4)


def test_unpad_cuts_every_leaf():
    tree = {"a": np.arange(8).reshape(4, 2), "b": (np.arange(4.0),)}
    cut = devs.unpad(tree, 3)
    assert cut["a"].shape == (3, 2) and cut["b"][0].shape == (3,)


def test_one_device_is_a_no_op():
    one = jax.devices()[:1]
    assert devs.batch_mesh(one) is None
    assert devs.n_devices(None) == 1
    rows = np.array([[0.5, 1.5], [1.0, 2.0], [2.0, 0.5]])
    placed = devs.spread(rows, None, np.float64)
    assert placed.shape == (3, 2)
    np.testing.assert_array_equal(np.asarray(placed), rows)
    assert len(placed.sharding.device_set) == 1
    with pytest.raises(ValueError, match="no devices"):
        devs.batch_mesh([])


def test_spread_places_the_rows_on_the_batch_axis():
    """A mesh (here of the visible devices, whatever their number) splits the padded
    rows along its ``batch`` axis, the other axes whole."""
    mesh = Mesh(np.array(jax.devices()), (devs.AXIS,))
    n = devs.n_devices(mesh)
    rows = np.arange(2.0 * (n + 1)).reshape(n + 1, 2)
    placed = devs.spread(rows, mesh)
    assert placed.shape == (devs.padded_size(n + 1, n), 2)
    assert placed.sharding.spec == PartitionSpec(devs.AXIS)
    assert placed.sharding.device_set == set(jax.devices())
    np.testing.assert_array_equal(np.asarray(devs.unpad(placed, n + 1)), rows)


SHARDED_CHECK = """
import json, sys
import jax
import numpy as np
jax.config.update("jax_enable_x64", True)
from porisph_jax import calibrate as cal, cases, devices as devs, sweep
from porisph_jax import differentiable as dj
from porisph_jax.scene import build_scene

assert jax.device_count() == 4, jax.devices()
cfg = cases.load_case("forchheimer_column").override(
    {"scene.dx": 0.02, "scene.dt": 5e-4, "porous[0].d50": 0.0025, "numerics.cg_rtol": 1e-12}
)
scene = build_scene(cfg)
keys = ("porous[0].alpha_factor", "porous[0].beta_factor")
model = dj.Model(scene, keys, 20, 10, (dj.Probe("velocity"),))
thetas = np.array([[0.7, 1.3], [1.0, 1.0], [1.4, 0.6]])  # 3 rows: padded to 4
spread, _, _, _ = sweep.batch_outputs(model, thetas)
alone, _, _, _ = sweep.batch_outputs(model, thetas, devices=jax.devices()[:1])
diff = max(
    float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float)), initial=0.0))
    for s, o in zip(spread, alone, strict=True)
    for a, b in zip(jax.tree_util.tree_leaves(s), jax.tree_util.tree_leaves(o), strict=True)
)
placed = devs.spread(thetas, devs.batch_mesh())
obs = cal.Observations(
    (cal.Series("velocity", tuple(model.times[1:]), (0.0,) * 2, (), 0.01),), keys, every=10
)
obs = cal.synthetic_observations(scene, obs, {keys[0]: 1.3, keys[1]: 0.7})
batches = []
make_batch = cal.make_batch_residuals
cal.make_batch_residuals = lambda *a: batches.append(a) or make_batch(*a)
fd = dict(max_iter=1, jacobian="fd")
jac4 = cal.calibrate(scene, obs, **fd).jacobian
n_batch4 = len(batches)
jac1 = cal.calibrate(scene, obs, devices=jax.devices()[:1], **fd).jacobian
json.dump(
    {
        "n_rollouts": len(spread),
        "placed_devices": len(placed.sharding.device_set),
        "placed_rows": placed.shape[0],
        "sweep_max_diff": diff,
        "variants_differ": float(abs(spread[0].records[-1, 0] - spread[2].records[-1, 0])),
        "fd_batches": [n_batch4, len(batches) - n_batch4],
        "jacobian_max_diff": float(np.max(np.abs(jac4 - jac1))),
        "jacobian_scale": float(np.max(np.abs(jac1))),
    },
    sys.stdout,
)
"""


@pytest.mark.integration
def test_sharded_over_four_host_devices_equals_one_device():
    """Four host devices (XLA_FLAGS, set before jax starts: a subprocess). A sweep batch of
    3 variants of the coarse Forchheimer column (36 particles, 20 steps) padded to 4 and
    spread over them gives the one-device batch's rollouts to 1e-12 (float64), and the
    difference Jacobian of a calibration as one spread batch equals its runs one after
    another on one device."""
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4"}
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run(
        [sys.executable, "-c", SHARDED_CHECK],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["n_rollouts"] == 3
    assert got["placed_devices"] == 4 and got["placed_rows"] == 4
    assert got["sweep_max_diff"] <= 1e-12
    assert got["variants_differ"] > 1e-4
    assert got["fd_batches"] == [1, 0]  # spread over 4 devices; one after another on 1
    assert got["jacobian_max_diff"] <= 1e-12 * max(got["jacobian_scale"], 1.0)
