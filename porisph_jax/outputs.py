"""Outputs to compare with measurements, written by ``porisph run`` at every output frame.

Beside the particle series (``io.ParticleWriter``) in the run folder::

    surface_profile.csv     t [s], step, x [m] (3-D: x, y), eta [m]: one row per column
                            and frame, the free-surface profile (``surface_profile``;
                            eta = nan in a dry column)
    probes.csv              t, step, then per [[probe]] NAME: NAME_head [m] (P / (rho_w
                            |g|) + z), NAME_pressure [Pa], NAME_u_x, NAME_u_z (3-D:
                            NAME_u_x, NAME_u_y, NAME_u_z) the Darcy velocity [m/s],
                            NAME_porosity [-] (``gauges.make_point_probe``)
    <name>_markers.xdmf     porous scenes: the porous markers as a point series of their
    <name>_markers.h5       own (open it in ParaView beside <name>.xdmf): ``kind`` the
    frames/<name>_markers_* material's index, ``porosity`` its eps0, ``head`` [m],
                            ``gradient`` the hydraulic gradient i = grad head [-],
                            ``velocity`` the Darcy velocity [m/s] (Shepard means of the
                            pore water, ``gauges.make_probe``)

Heads are taken from z = 0 (the scene's coordinates). A restart cuts each file at the
restart's step and continues it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from porisph_jax import gauges, io, surface_profile
from porisph_jax.config import SceneConfig
from porisph_jax.state import Scene

PROFILE_FILE = "surface_profile.csv"
PROBES_FILE = "probes.csv"
_AXES = {2: ("x", "z"), 3: ("x", "y", "z")}


def probe_header(cfg: SceneConfig) -> tuple[str, ...]:
    """The columns of probes.csv (module doc)."""
    quantities = ["head", "pressure", *(f"u_{a}" for a in _AXES[cfg.dim]), "porosity"]
    return ("t", "step", *(f"{q.name}_{k}" for q in cfg.probe for k in quantities))


def probe_row(values: dict) -> list[float]:
    """One probes.csv row's values after t and step, probe by probe (module doc)."""
    parts = [
        np.asarray(values["head"])[:, None],
        np.asarray(values["pressure"])[:, None],
        np.asarray(values["velocity"]),
        np.asarray(values["porosity"])[:, None],
    ]
    return np.concatenate(parts, axis=1).ravel().tolist()


def marker_series(out_dir: Path, name: str, kind, dim: int, restart_step: int | None):
    """The markers' point series: reopened and cut at ``restart_step`` (a restart into a
    folder that holds one of as many markers), else a new one."""
    if restart_step is not None and (out_dir / f"{name}.h5").exists():
        writer = io.ParticleWriter.reopen(out_dir, name, drop_after=restart_step)
        if writer.n == len(kind):
            return writer
    return io.ParticleWriter(out_dir, name, kind, dim)


class FrameOutputs:
    """``outputs(particles)``: write one output frame's rows (module doc).

    cfg, scene: the run's config and scene; out_dir: the run folder; restart_step: the
    step a restart continues from (None: new files).
    """

    def __init__(
        self, cfg: SceneConfig, scene: Scene, out_dir: Path, restart_step: int | None = None
    ):
        self.out_dir = Path(out_dir)
        self._nf = scene.facts.n_fluid
        self._dim = scene.facts.dim
        self._columns = surface_profile.columns(cfg, scene.particles.x)
        self._centres = self._columns.centres
        axes = _AXES[self._dim][:-1]
        self._profile = io.CsvSeries(
            self.out_dir / PROFILE_FILE, ("t", "step", *axes, "eta"), after_step=restart_step
        )
        points = [q.point for q in cfg.probe]
        self._point_probe = gauges.make_point_probe(scene, points)
        self._probes = None
        if cfg.probe:
            self._probes = io.CsvSeries(
                self.out_dir / PROBES_FILE, probe_header(cfg), after_step=restart_step
            )
        self._markers = None
        if scene.facts.porous:
            porous = scene.boundary.porous
            self._keep = np.flatnonzero(np.asarray(porous.wall) == 0.0)
            material = np.asarray(porous.material)[self._keep]
            self._marker_x = np.asarray(porous.x)[self._keep]
            self._marker_eps = np.asarray(scene.params.materials.eps0)[material]
            self._marker_probe = gauges.make_probe(scene, np.zeros((0, self._dim)), 0.0)
            self._neighbours = gauges.ProbeNeighbours(scene)
            self._markers = marker_series(
                self.out_dir, f"{cfg.scene.name}_markers", material, self._dim, restart_step
            )

    def files(self) -> dict:
        """The files written (summary.json's ``output``)."""
        out = {"surface_profile": PROFILE_FILE}
        if self._probes is not None:
            out["probes"] = PROBES_FILE
        if self._markers is not None:
            out["markers_xdmf"] = self._markers.xdmf_path.name
        return out

    def __call__(self, particles) -> None:
        t, step = float(particles.t), int(particles.step)
        values = self._point_probe(particles)
        x = np.asarray(particles.x)
        delta = np.asarray(values["volume"]) ** (1.0 / self._dim)
        eta = surface_profile.eta(self._columns, x[: self._nf], delta, x[self._nf :])
        self._profile.append(
            [t, step, *c, e] for c, e in zip(self._centres.tolist(), eta.tolist(), strict=True)
        )
        if self._probes is not None:
            self._probes.append([[t, step, *probe_row(values)]])
        if self._markers is not None:
            out = self._marker_probe(particles, self._neighbours(particles))
            fields = {"x": self._marker_x, "porosity": self._marker_eps}
            for key in ("head", "gradient", "velocity"):
                fields[key] = np.asarray(out[key])[self._keep]
            self._markers.write_frame(t, step, fields)
