"""Output kept out of the numerics: per-frame HDF5, an XDMF 3 index, summary.json.

Layout of one particle series ``name`` in ``out_dir``::

    out_dir/
      <name>.h5                    static: kind (N,), connectivity (N,), attrs dim, n_particles
      <name>.xdmf                  XDMF 3 Temporal collection over the frames (open in ParaView)
      frames/<name>_<step:08d>.h5  one file per output frame: attrs t, step; one dataset a field
      summary.json                 (write_summary) run summary

Crash safety: every file is written to a temporary file in its own folder, fsynced and then
renamed onto its final name (``os.replace`` is atomic on POSIX), so a run killed at any moment
leaves every finished file readable and loses at most the frame in progress. The XDMF index is
rewritten after each frame; ``ParticleWriter.reopen`` rebuilds it from the frame files on disk.

For ParaView, 2-D vectors (and the 2-D positions) are stored padded with a zero third
component, and 2-D tensors padded to 3 x 3; ``read_frames`` strips the padding again, so what
comes back has the shapes that were written. Booleans are stored as uint8 (XDMF has no
boolean) and come back as bool.

Only numpy and h5py: jax arrays are accepted wherever ``np.asarray`` accepts them.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import re
import tempfile
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import h5py
import numpy as np

FORMAT_VERSION = 1
FRAMES_DIR = "frames"

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_FIELD_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_RESERVED_FIELDS = frozenset({"kind", "connectivity"})


# --------------------------------------------------------------------------- atomic files


def _fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    """Make a rename durable (POSIX); silently skipped where folders cannot be opened."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Context manager yielding a temporary path that replaces ``path`` on success.

    The temporary file lies in the same folder (so the final ``os.replace`` is a rename on
    one file system), is fsynced before the rename, and is removed if the block raises, in
    which case an existing ``path`` is left untouched. The folder is created if missing.

        with atomic_path("out/a.h5") as tmp:
            with h5py.File(tmp, "w") as f: ...
    """
    path = Path(path)
    folder = path.parent
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        _fsync_path(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(folder)


def atomic_write(path: str | os.PathLike, write_fn: Callable[[Path], Any]) -> Path:
    """Call ``write_fn(tmp_path)`` to write a temporary file, then move it onto ``path``.

    ``write_fn`` gets the temporary file's path (it exists, empty) and may open it in any
    way (``open``, ``h5py.File(tmp, "w")``, ``np.save``); if it raises, ``path`` keeps its
    old content and the temporary file is removed. Returns ``Path(path)``.
    """
    with atomic_path(path) as tmp:
        write_fn(tmp)
    return Path(path)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", **open_kwargs) -> Iterator[IO]:
    """``open`` for writing whose result appears under ``path`` only when the block ends.

    ``mode`` is "w" (text, utf-8 unless ``encoding`` is given) or "wb".
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w' or 'wb', got {mode!r}")
    if mode == "w":
        open_kwargs.setdefault("encoding", "utf-8")
    with atomic_path(path) as tmp, open(tmp, mode, **open_kwargs) as f:
        yield f


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (utf-8) to ``path`` atomically."""
    with atomic_open(path, "w") as f:
        f.write(text)
    return Path(path)


# --------------------------------------------------------------------------- particle frames


@dataclass(frozen=True)
class FieldInfo:
    """One stored field of a frame.

    name: dataset name; attribute_type: "Geometry" (for ``x``), "Scalar", "Vector",
    "Tensor" or "Matrix"; shape: stored shape (padded for ParaView); dtype: stored numpy
    dtype string.
    """

    name: str
    attribute_type: str
    shape: tuple[int, ...]
    dtype: str


@dataclass(frozen=True)
class FrameRecord:
    """One output frame on disk: time t [s], step, file relative to out_dir, its fields."""

    t: float
    step: int
    file: str
    fields: tuple[FieldInfo, ...]


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ValueError(
            f"output name {name!r} must be a plain file name of letters, digits, '_', '.', '-'"
        )
    return name


def _static_path(out_dir: Path, name: str) -> Path:
    return out_dir / f"{name}.h5"


def _frame_name(name: str, step: int) -> str:
    return f"{name}_{step:08d}.h5"


def _frame_re(name: str) -> re.Pattern:
    return re.compile(rf"^{re.escape(name)}_(\d{{8,}})\.h5$")


def _canonical_dtype(arr: np.ndarray, field: str) -> tuple[np.ndarray, bool]:
    """Cast to a dtype that XDMF can describe; returns (array, was_bool)."""
    if arr.dtype == np.bool_:
        return arr.astype(np.uint8), True
    k, size = arr.dtype.kind, arr.dtype.itemsize
    if k == "f":
        return (arr if size in (4, 8) else arr.astype(np.float64)), False
    if k == "i":
        return arr, False
    if k == "u":
        return (arr if size <= 4 else arr.astype(np.int64)), False
    raise TypeError(f"field {field!r}: dtype {arr.dtype} cannot be written (want float/int/bool)")


def _xdmf_number(dtype: np.dtype) -> tuple[str, int]:
    dtype = np.dtype(dtype)
    size = dtype.itemsize
    if dtype.kind == "f":
        return "Float", size
    if dtype.kind == "i":
        return {1: "Char", 2: "Short", 4: "Int", 8: "Int"}[size], size
    if dtype.kind == "u":
        return {1: "UChar", 2: "UShort", 4: "UInt"}[size], size
    raise TypeError(f"no XDMF number type for {dtype}")


def _layout(name: str, arr: np.ndarray, n: int, dim: int) -> tuple[str, np.ndarray]:
    """Attribute type and the (padded / flattened) array to store, for one field."""
    if arr.ndim == 0 or arr.shape[0] != n:
        raise ValueError(
            f"field {name!r} has shape {arr.shape}; every field is per particle, shape (N, ...)"
            f" with N = {n}"
        )
    if name == "x":
        if arr.shape != (n, dim):
            raise ValueError(f"field 'x' must have shape (N, D) = {(n, dim)}, got {arr.shape}")
        return "Geometry", np.pad(arr, ((0, 0), (0, 3 - dim)))
    if arr.ndim == 1:
        return "Scalar", arr
    if arr.shape[1:] == (dim,):
        return "Vector", np.pad(arr, ((0, 0), (0, 3 - dim)))
    if arr.shape[1:] == (dim, dim):
        padded = np.pad(arr, ((0, 0), (0, 3 - dim), (0, 3 - dim)))
        return "Tensor", padded.reshape(n, 9)
    return "Matrix", arr.reshape(n, -1)


def _unlayout(data: np.ndarray, attribute_type: str, orig_shape: tuple[int, ...]) -> np.ndarray:
    """Invert ``_layout``: strip the ParaView padding, restore the written shape."""
    if data.shape == orig_shape:
        return data
    if attribute_type in ("Geometry", "Vector"):
        return data[:, : orig_shape[1]]
    if attribute_type == "Tensor":
        d = orig_shape[1]
        return data.reshape(-1, 3, 3)[:, :d, :d]
    return data.reshape(orig_shape)


def _read_frame_record(path: Path, rel: str) -> FrameRecord:
    with h5py.File(path, "r") as f:
        t = float(f.attrs["t"])
        step = int(f.attrs["step"])
        infos = []
        for key in f:
            ds = f[key]
            infos.append(
                FieldInfo(key, str(ds.attrs["attribute_type"]), tuple(ds.shape), ds.dtype.str)
            )
    return FrameRecord(t=t, step=step, file=rel, fields=tuple(infos))


class ParticleWriter:
    """Append particle output frames as HDF5 files and keep an XDMF 3 index for ParaView.

    Args:
      out_dir: output folder (created).
      name: series name; gives ``<name>.h5`` (static), ``<name>.xdmf``, ``frames/<name>_*.h5``.
      kind: (N,) int particle kind (0 fluid, 1 wall, 2 thin wall), shown as attribute "kind".
      dim: spatial dimension D (2 or 3).
      overwrite: a new writer starts a new series: existing frame files of this name are
        deleted (default). With ``overwrite=False`` it raises ``FileExistsError`` instead;
        use ``ParticleWriter.reopen`` to continue a series after a restart.
    """

    def __init__(
        self, out_dir: str | os.PathLike, name: str, kind, dim: int, *, overwrite: bool = True
    ):
        self._init_common(out_dir, name, kind, dim)
        old = self._frame_files_on_disk()
        if old and not overwrite:
            raise FileExistsError(
                f"{self.frames_dir} already holds {len(old)} frame(s) of {name!r}; pass "
                "overwrite=True to start a new series or use ParticleWriter.reopen to go on"
            )
        for _, path in old:
            path.unlink()
        self._clean_temporaries()
        atomic_write(self.static_path, self._write_static)
        self._records: list[FrameRecord] = []
        self.write_xdmf()

    def _init_common(self, out_dir, name, kind, dim) -> None:
        self.out_dir = Path(out_dir)
        self.name = _check_name(name)
        kind = np.asarray(kind)
        if kind.ndim != 1 or kind.dtype.kind not in "iub":
            raise ValueError(f"kind must be an (N,) integer array, got {kind.dtype} {kind.shape}")
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim}")
        self.kind = kind.astype(np.int32)
        self.dim = int(dim)
        self.n = int(kind.shape[0])
        self.frames_dir = self.out_dir / FRAMES_DIR
        self.frames_dir.mkdir(parents=True, exist_ok=True)
        self.static_path = _static_path(self.out_dir, self.name)
        self.xdmf_path = self.out_dir / f"{self.name}.xdmf"

    @classmethod
    def reopen(
        cls, out_dir: str | os.PathLike, name: str, *, drop_after: int | None = None
    ) -> ParticleWriter:
        """Continue a series (restart): rebuild the frame list from the files on disk.

        Reads ``kind`` and ``dim`` from ``<name>.h5``, lists ``frames/<name>_*.h5`` (a frame
        file that cannot be read is skipped with a warning), deletes the frames with
        ``step > drop_after`` when given (the restart goes back to that step), removes
        temporary files a killed run left behind, and rewrites the XDMF index.
        """
        out_dir = Path(out_dir)
        static = _static_path(out_dir, _check_name(name))
        if not static.exists():
            raise FileNotFoundError(f"no particle series {name!r} in {out_dir} ({static} missing)")
        with h5py.File(static, "r") as f:
            kind = f["kind"][()]
            dim = int(f.attrs["dim"])
        self = cls.__new__(cls)
        self._init_common(out_dir, name, kind, dim)
        self._clean_temporaries()
        records = []
        for step, path in self._frame_files_on_disk():
            if drop_after is not None and step > drop_after:
                path.unlink()
                continue
            try:
                records.append(_read_frame_record(path, f"{FRAMES_DIR}/{path.name}"))
            except (OSError, KeyError, ValueError) as e:
                warnings.warn(f"skipping unreadable frame file {path}: {e}", stacklevel=2)
        self._records = sorted(records, key=lambda r: r.step)
        self.write_xdmf()
        return self

    # -- files

    def _frame_files_on_disk(self) -> list[tuple[int, Path]]:
        pattern = _frame_re(self.name)
        found = []
        for path in self.frames_dir.iterdir():
            m = pattern.match(path.name)
            if m:
                found.append((int(m.group(1)), path))
        return sorted(found)

    def _clean_temporaries(self) -> None:
        """Remove the temporary files of a killed run (``.<name>_*.h5.*.tmp``)."""
        for path in self.frames_dir.glob(f".{self.name}_[0-9]*.tmp"):
            with contextlib.suppress(OSError):
                path.unlink()
        for path in self.out_dir.glob(f".{self.name}.*.tmp"):
            with contextlib.suppress(OSError):
                path.unlink()

    def _write_static(self, tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["dim"] = self.dim
            f.attrs["n_particles"] = self.n
            f.create_dataset("kind", data=self.kind)
            f.create_dataset("connectivity", data=np.arange(self.n, dtype=np.int32))

    @property
    def frames(self) -> tuple[FrameRecord, ...]:
        """The frames written so far, by step."""
        return tuple(self._records)

    def __len__(self) -> int:
        return len(self._records)

    def write_frame(self, t: float, step: int, fields: Mapping[str, Any]) -> Path:
        """Write one frame to ``frames/<name>_<step:08d>.h5`` and update the XDMF index.

        Args:
          t: simulation time [s] (finite).
          step: step count (>= 0); writing a step again replaces that frame.
          fields: per-particle arrays; must hold ``x`` (N, D) [m]; may hold scalars (N,)
            such as ``p`` [Pa], ``eps``, ``free_surface`` (bool), vectors (N, D) such as
            ``u`` [m/s], tensors (N, D, D) and other (N, ...) arrays (stored as Matrix).
        Returns the frame file's path.
        """
        t = float(t)
        step = int(step)
        if not math.isfinite(t):
            raise ValueError(f"frame time must be finite, got t = {t} at step {step}")
        if step < 0:
            raise ValueError(f"step must be >= 0, got {step}")
        if "x" not in fields:
            raise ValueError("fields must include 'x' (N, D) particle positions")
        prepared = []
        for key, value in fields.items():
            if not isinstance(key, str) or not _FIELD_RE.match(key):
                raise ValueError(f"field name {key!r} must be an identifier")
            if key in _RESERVED_FIELDS:
                raise ValueError(f"field name {key!r} is reserved (static data of the series)")
            arr = np.asarray(value)
            orig_shape = arr.shape
            arr, was_bool = _canonical_dtype(arr, key)
            attribute_type, stored = _layout(key, arr, self.n, self.dim)
            prepared.append(
                (key, attribute_type, np.ascontiguousarray(stored), orig_shape, was_bool)
            )

        def write(tmp: Path) -> None:
            with h5py.File(tmp, "w") as f:
                f.attrs["format_version"] = FORMAT_VERSION
                f.attrs["t"] = t
                f.attrs["step"] = step
                f.attrs["dim"] = self.dim
                f.attrs["n_particles"] = self.n
                for key, attribute_type, stored, orig_shape, was_bool in prepared:
                    ds = f.create_dataset(key, data=stored)
                    ds.attrs["attribute_type"] = attribute_type
                    ds.attrs["shape"] = np.asarray(orig_shape, dtype=np.int64)
                    ds.attrs["bool"] = was_bool

        file_name = _frame_name(self.name, step)
        path = atomic_write(self.frames_dir / file_name, write)
        record = FrameRecord(
            t=t,
            step=step,
            file=f"{FRAMES_DIR}/{file_name}",
            fields=tuple(FieldInfo(k, a, s.shape, s.dtype.str) for k, a, s, _, _ in prepared),
        )
        self._records = sorted(
            [r for r in self._records if r.step != step] + [record], key=lambda r: r.step
        )
        self.write_xdmf()
        return path

    # -- XDMF

    def xdmf_text(self) -> str:
        """The XDMF 3 document for the frames so far (a Temporal collection of Uniform grids)."""
        n = self.n
        root = ET.Element("Xdmf", Version="3.0")
        domain = ET.SubElement(root, "Domain")
        series = ET.SubElement(
            domain, "Grid", Name=self.name, GridType="Collection", CollectionType="Temporal"
        )
        static = self.static_path.name

        def data_item(parent, ref: str, shape: tuple[int, ...], dtype) -> None:
            number, precision = _xdmf_number(dtype)
            item = ET.SubElement(
                parent,
                "DataItem",
                Dimensions=" ".join(map(str, shape)),
                NumberType=number,
                Precision=str(precision),
                Format="HDF",
            )
            item.text = ref

        for rec in self._records:
            grid = ET.SubElement(
                series, "Grid", Name=f"{self.name}_{rec.step:08d}", GridType="Uniform"
            )
            ET.SubElement(grid, "Time", Value=repr(rec.t))
            topo = ET.SubElement(
                grid,
                "Topology",
                TopologyType="Polyvertex",
                NumberOfElements=str(n),
                NodesPerElement="1",
            )
            data_item(topo, f"{static}:/connectivity", (n, 1), np.int32)
            for info in rec.fields:
                ref = f"{rec.file}:/{info.name}"
                if info.attribute_type == "Geometry":
                    geom = ET.SubElement(grid, "Geometry", GeometryType="XYZ")
                    data_item(geom, ref, info.shape, info.dtype)
            attr = ET.SubElement(
                grid, "Attribute", Name="kind", AttributeType="Scalar", Center="Node"
            )
            data_item(attr, f"{static}:/kind", (n,), np.int32)
            for info in rec.fields:
                if info.attribute_type == "Geometry":
                    continue
                attr = ET.SubElement(
                    grid,
                    "Attribute",
                    Name=info.name,
                    AttributeType=info.attribute_type,
                    Center="Node",
                )
                data_item(attr, f"{rec.file}:/{info.name}", info.shape, info.dtype)
        ET.indent(root, space="  ")
        body = ET.tostring(root, encoding="unicode")
        return '<?xml version="1.0" ?>\n<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>\n' + body + "\n"

    def write_xdmf(self) -> Path:
        """(Re)write ``<name>.xdmf`` atomically from the in-memory frame list."""
        return atomic_write_text(self.xdmf_path, self.xdmf_text())


def read_static(out_dir: str | os.PathLike, name: str) -> dict[str, Any]:
    """The static data of a series: ``{"kind": (N,) int32, "dim": D, "n_particles": N}``."""
    with h5py.File(_static_path(Path(out_dir), _check_name(name)), "r") as f:
        return {
            "kind": f["kind"][()],
            "dim": int(f.attrs["dim"]),
            "n_particles": int(f.attrs["n_particles"]),
        }


def read_frames(
    out_dir: str | os.PathLike, name: str, fields: Iterable[str] | None = None
) -> list[tuple[float, int, dict[str, np.ndarray]]]:
    """Read every frame of a series from ``frames/`` (not through the XDMF), by step.

    Returns a list of ``(t, step, {field: array})`` with the shapes and dtypes as written
    (padding removed, booleans restored). ``fields`` selects a subset (missing ones skipped).
    """
    out_dir = Path(out_dir)
    _check_name(name)
    pattern = _frame_re(name)
    frames_dir = out_dir / FRAMES_DIR
    paths = (
        sorted((int(m.group(1)), p) for p in frames_dir.iterdir() if (m := pattern.match(p.name)))
        if frames_dir.is_dir()
        else []
    )
    wanted = None if fields is None else set(fields)
    out = []
    for _, path in paths:
        with h5py.File(path, "r") as f:
            data = {}
            for key in f:
                if wanted is not None and key not in wanted:
                    continue
                ds = f[key]
                arr = _unlayout(
                    ds[()],
                    str(ds.attrs["attribute_type"]),
                    tuple(int(s) for s in ds.attrs["shape"]),
                )
                if bool(ds.attrs["bool"]):
                    arr = arr.astype(bool)
                data[key] = arr
            out.append((float(f.attrs["t"]), int(f.attrs["step"]), data))
    return out


# --------------------------------------------------------------------------- CSV series


def _csv_cell(value) -> str:
    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
        return str(int(value))
    return repr(float(value))


class CsvSeries:
    """Rows appended to a CSV file as a run goes (one header line, comma-separated).

    Args:
      path: the file; a new series writes it with ``header`` only.
      header: the column names; one of them is ``step``.
      after_step: continue a series (restart): an existing file with this header keeps
        its rows with ``step <= after_step`` (rewritten atomically, a partly written
        last line dropped); otherwise a new series.

    Each :meth:`append` is flushed to disk, so a killed run leaves the rows of its
    finished frames. Integers are written as such, floats in their shortest exact form,
    NaN as ``nan``.
    """

    def __init__(self, path: str | os.PathLike, header, *, after_step: int | None = None):
        self.path = Path(path)
        self.header = tuple(header)
        step = self.header.index("step")
        kept: list[str] = []
        if after_step is not None and self.path.exists():
            lines = self.path.read_text(encoding="utf-8").split("\n")[:-1]  # whole lines
            if lines and lines[0] == ",".join(self.header):
                for line in lines[1:]:
                    cells = line.split(",")
                    if len(cells) == len(self.header) and int(cells[step]) <= after_step:
                        kept.append(line)
        text = "".join(f"{line}\n" for line in [",".join(self.header), *kept])
        atomic_write_text(self.path, text)

    def append(self, rows) -> None:
        """Append rows (sequences of len(header) numbers) and flush them to disk."""
        text = "".join(",".join(_csv_cell(v) for v in row) + "\n" for row in rows)
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())


def read_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A :class:`CsvSeries` file as {column: (rows,) float array}."""
    with open(path, encoding="utf-8") as f:
        header = f.readline().strip().split(",")
        lines = [line for line in f if line.strip()]
    data = np.zeros((0, len(header)))
    if lines:
        data = np.loadtxt(lines, delimiter=",", ndmin=2).reshape(-1, len(header))
    return {name: data[:, k] for k, name in enumerate(header)}


# --------------------------------------------------------------------------- summary.json


def jsonable(obj: Any, where: str = "summary") -> Any:
    """Convert numpy/jax values, dataclasses, paths to JSON; non-finite floats to strings."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, (int, np.integer)) and not isinstance(obj, np.bool_):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return v
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v, f"{where}.{k}") for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {
            f.name: jsonable(getattr(obj, f.name), f"{where}.{f.name}")
            for f in dataclasses.fields(obj)
        }
    if isinstance(obj, np.ndarray) or hasattr(obj, "__array__"):
        arr = np.asarray(obj)
        if arr.dtype.kind in "biuf":
            return jsonable(arr.tolist(), where) if arr.ndim else jsonable(arr.item(), where)
    raise TypeError(f"{where}: cannot write a {type(obj).__name__} to JSON")


def write_summary(
    out_dir: str | os.PathLike, summary: Mapping[str, Any], *, filename: str = "summary.json"
) -> Path:
    """Write ``summary`` to ``out_dir/summary.json`` atomically (indented, strict JSON).

    numpy/jax scalars and arrays become numbers and (nested) lists, dataclasses become
    objects, paths strings; NaN and +-inf become the strings "nan", "inf", "-inf" so the
    file stays valid JSON. Raises ``TypeError`` naming the key of a value it cannot convert.
    """
    return write_json(Path(out_dir) / filename, summary)


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` to ``path`` atomically as indented strict JSON (``jsonable``: the
    conversions of ``write_summary``); records, benchmarks and sweeps use it."""
    text = json.dumps(jsonable(obj), indent=2, allow_nan=False) + "\n"
    return atomic_write_text(path, text)


def read_summary(out_dir: str | os.PathLike, *, filename: str = "summary.json") -> dict:
    """Read ``summary.json`` back (non-finite values stay the strings "nan"/"inf"/"-inf")."""
    with open(Path(out_dir) / filename, encoding="utf-8") as f:
        return json.load(f)
