"""Solid and fluid shapes: inside tests, exact closest surface points, distances, normals.

Pure numpy, float64, run once at scene set-up (never under ``jit``). Coordinates are
``(x, z)`` in 2D and ``(x, y, z)`` in 3D; the last coordinate is vertical.

Every shape answers, for points ``p`` of shape ``(n, D)`` [m]:

* ``contains(p, thickness=None) -> (n,) bool``: inside the (closed) solid; with a
  ``thickness``, only the part of the solid within that depth of its fluid-facing surface
  (for a :class:`Tank`, the square-cornered shell of that thickness).
* ``closest_surface_point(p) -> (n, D)``: the exact closest point on the fluid-facing
  surface (for a :class:`Box`, a :class:`Polygon` and a :class:`Prism` their whole
  boundary, for a :class:`Tank` the inner box boundary minus its open top).
* ``distance(p) -> (n,)`` [m] and ``normal(p) -> (n, D)``: ``|c - p|`` and the unit vector
  ``(c - p) / |c - p|`` with ``c`` the closest surface point. For a point inside the
  solid it points out of the solid towards the fluid, as METHOD.md §6 wants for the wall
  normal ``n_j`` (so the virtual marker is ``x_j + d_j n_j``). For a point lying on the
  surface (``distance == 0``) the normal is the outward (solid → fluid) normal of the
  face it lies on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Vector = tuple[float, ...]

# Points within ``_REL_TOL * extent`` of a boundary count as on it (closed inclusion that
# does not depend on round-off in lattice coordinates).
_REL_TOL = 1e-10


# --------------------------------------------------------------------------- helpers


def as_points(points, dim: int) -> np.ndarray:
    """Return ``points`` as a float64 array of shape (n, dim); a single point becomes (1, dim)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 1:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != dim:
        raise ValueError(f"points must have shape (n, {dim}), got {np.shape(points)}")
    return p


def unit_normals(
    points: np.ndarray, closest: np.ndarray, fallback: np.ndarray, tol: float
) -> np.ndarray:
    """Unit vectors (closest - points) / |closest - points|, (n, D).

    Where the distance is <= ``tol`` [m] the direction is undefined and ``fallback``
    (n, D), a unit face normal, is used instead.
    """
    v = closest - points
    r = np.linalg.norm(v, axis=1)
    ok = r > tol
    out = np.array(fallback, dtype=np.float64, copy=True)
    out[ok] = v[ok] / r[ok, None]
    return out


@dataclass(frozen=True)
class Faces:
    """A set of axis-aligned planar faces (segments in 2D, rectangles in 3D).

    lo, hi: (m, D) corners of each face (``lo[k, axis[k]] == hi[k, axis[k]]``) [m];
    axis: (m,) the axis each face is normal to; normal: (m, D) unit normal of each face
    pointing from the solid into the fluid.
    """

    lo: np.ndarray
    hi: np.ndarray
    axis: np.ndarray
    normal: np.ndarray

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest point on the union of faces, (n, D), and the index of its face, (n,).

        Exact: the closest point of an axis-aligned face is the clamp of p into it.
        """
        c = np.clip(points[:, None, :], self.lo[None], self.hi[None])  # (n, m, D)
        d2 = np.sum((c - points[:, None, :]) ** 2, axis=2)  # (n, m)
        k = np.argmin(d2, axis=1)
        return c[np.arange(len(points)), k], k


def box_faces(lo: np.ndarray, hi: np.ndarray, inward: bool, skip_top: bool) -> Faces:
    """The 2D faces of the box [lo, hi], (2 D or 2 D - 1 faces).

    ``inward``: normals point into the box (a tank: the fluid is inside), otherwise out
    of it (a solid box). ``skip_top``: omit the face z = hi[-1] (an open tank).
    """
    dim = len(lo)
    los, his, axes, normals = [], [], [], []
    for ax in range(dim):
        for side, value in ((-1.0, lo[ax]), (1.0, hi[ax])):
            if skip_top and ax == dim - 1 and side > 0:
                continue
            f_lo, f_hi = lo.copy(), hi.copy()
            f_lo[ax] = f_hi[ax] = value
            n = np.zeros(dim)
            n[ax] = -side if inward else side
            los.append(f_lo)
            his.append(f_hi)
            axes.append(ax)
            normals.append(n)
    return Faces(np.array(los), np.array(his), np.array(axes), np.array(normals))


def _segment_feet(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The closest point of each 2D segment a[k]–b[k] (m, 2) to each point, (n, m, 2):
    an end, or the foot of the perpendicular ``p - ((p - a) . n) n`` (n the unit segment
    normal), so that ``c - p`` is exactly parallel to n."""
    ab = b - a  # (m, 2)
    length = np.linalg.norm(ab, axis=1)  # (m,)
    n = np.stack([ab[:, 1], -ab[:, 0]], axis=1) / length[:, None]  # (m, 2) unit normals
    ap = points[:, None, :] - a[None]  # (n, m, 2)
    t = np.sum(ap * ab[None], axis=2) / (length**2)[None]  # (n, m)
    foot = points[:, None, :] - np.sum(ap * n[None], axis=2)[..., None] * n[None]
    return np.where((t <= 0.0)[..., None], a[None], np.where((t >= 1.0)[..., None], b[None], foot))


def closest_point_on_segments(
    points: np.ndarray, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Exact closest point on a union of 2D segments a[k]–b[k] (m, 2), and its index.

    points: (n, 2); returns (n, 2) closest points and (n,) segment indices. Where the
    foot of the perpendicular lies inside a segment it is computed as
    ``p - ((p - a) . n) n`` with n the unit segment normal, so that ``c - p`` is exactly
    parallel to n (an axis-aligned edge gives an exactly axis-aligned normal).
    """
    c = _segment_feet(points, a, b)  # (n, m, 2)
    d2 = np.sum((c - points[:, None, :]) ** 2, axis=2)
    k = np.argmin(d2, axis=1)
    return c[np.arange(len(points)), k], k


def segment_candidates(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The closest point of each 2D segment a[k]–b[k] (m, 2) to each point, (n, m, 2).

    An axis-aligned segment gives the clamp of the point into it, exactly as
    :meth:`Faces.closest` does; any other segment the point of :func:`_segment_feet`.
    """
    aligned = np.any(b - a == 0.0, axis=1)  # (m,)
    clamp = np.clip(points[:, None, :], np.minimum(a, b)[None], np.maximum(a, b)[None])
    return np.where(aligned[None, :, None], clamp, _segment_feet(points, a, b))


def signed_area(vertices) -> float:
    """Signed area of a 2D polygon [m^2] (shoelace), > 0 for counter-clockwise vertices."""
    v = np.asarray(vertices, dtype=np.float64)
    x, z = v[:, 0], v[:, 1]
    return 0.5 * float(np.sum(x * np.roll(z, -1) - np.roll(x, -1) * z))


def _segments_intersect(p1, p2, q1, q2) -> bool:
    """Whether closed segments p1–p2 and q1–q2 (2D) share a point."""

    def orient(a, b, c):
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    def on_segment(a, b, c):  # c collinear with a–b: is it within the bounding box?
        return min(a[0], b[0]) <= c[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= c[1] <= max(
            a[1], b[1]
        )

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    if ((d1 > 0 > d2) or (d1 < 0 < d2)) and ((d3 > 0 > d4) or (d3 < 0 < d4)):
        return True
    return (
        (d1 == 0 and on_segment(q1, q2, p1))
        or (d2 == 0 and on_segment(q1, q2, p2))
        or (d3 == 0 and on_segment(p1, p2, q1))
        or (d4 == 0 and on_segment(p1, p2, q2))
    )


def polygon_problem(vertices) -> str | None:
    """Why ``vertices`` (m, 2) is not a simple polygon, or None if it is one.

    Checks: at least 3 vertices, finite, no repeated consecutive vertex, non-zero area,
    and no two non-adjacent edges touching (no self-intersection). O(m^2), for set-up.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2:
        return f"vertices must be a list of [x, z] pairs, got shape {v.shape}"
    m = len(v)
    if m < 3:
        return f"a polygon needs at least 3 vertices, got {m}"
    if not np.all(np.isfinite(v)):
        return "vertices must be finite"
    for i in range(m):
        if np.array_equal(v[i], v[(i + 1) % m]):
            return f"vertices {i} and {(i + 1) % m} coincide"
    for i in range(m):
        for j in range(i + 1, m):
            if j == i + 1 or (i == 0 and j == m - 1):  # adjacent edges share a vertex
                # ... but must not overlap beyond it (a zero-angle spike)
                a, b = (i, j) if j == i + 1 else (j, i)  # edge a ends where edge b starts
                p, q, r = v[a], v[(a + 1) % m], v[(b + 1) % m]
                cross = (q[0] - p[0]) * (r[1] - q[1]) - (q[1] - p[1]) * (r[0] - q[0])
                dot = (q[0] - p[0]) * (r[0] - q[0]) + (q[1] - p[1]) * (r[1] - q[1])
                if cross == 0 and dot < 0:
                    return f"edges {a} and {b} fold back onto each other"
                continue
            if _segments_intersect(v[i], v[(i + 1) % m], v[j], v[(j + 1) % m]):
                return f"edges {i} and {j} intersect (the polygon is not simple)"
    if signed_area(v) == 0.0:
        return "the polygon has zero area"
    return None


def points_in_polygon(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Crossing-number test: (n,) bool, True strictly inside (boundary points arbitrary)."""
    x, z = points[:, 0:1], points[:, 1:2]  # (n, 1)
    a = vertices  # (m, 2)
    b = np.roll(vertices, -1, axis=0)
    straddles = (a[None, :, 1] > z) != (b[None, :, 1] > z)  # (n, m)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[None, :, 0] + (z - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (
            b[None, :, 1] - a[None, :, 1]
        )
    crossings = straddles & (x < x_cross)
    return (np.sum(crossings, axis=1) % 2) == 1


# --------------------------------------------------------------------------- shapes


class _Shape:
    """Shared ``distance``/``normal``/``contains`` logic; subclasses supply the rest."""

    dim: int

    def _tol(self) -> float:  # pragma: no cover - overridden
        raise NotImplementedError

    def _closest_and_face_normal(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError  # pragma: no cover

    def _inside_solid(self, p: np.ndarray) -> np.ndarray:
        raise NotImplementedError  # pragma: no cover

    def closest_surface_point(self, points) -> np.ndarray:
        """Exact closest point on the fluid-facing surface, (n, D) [m]."""
        return self._closest_and_face_normal(as_points(points, self.dim))[0]

    def distance(self, points) -> np.ndarray:
        """Distance to the fluid-facing surface, (n,) [m] (unsigned)."""
        p = as_points(points, self.dim)
        return np.linalg.norm(self.closest_surface_point(p) - p, axis=1)

    def normal(self, points) -> np.ndarray:
        """Unit (closest - p)/|closest - p|, (n, D); the face normal where p is on it."""
        p = as_points(points, self.dim)
        c, fallback = self._closest_and_face_normal(p)
        return unit_normals(p, c, fallback, self._tol())

    def contains(self, points, thickness: float | None = None) -> np.ndarray:
        """Inside the closed solid, (n,) bool; with ``thickness`` [m], only to that depth."""
        p = as_points(points, self.dim)
        inside = self._inside_solid(p)
        if thickness is not None:
            inside &= self.distance(p) <= thickness + self._tol()
        return inside

    def bounds(self, thickness: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corner (D,) of a box enclosing the solid [m]."""
        raise NotImplementedError  # pragma: no cover


def _vec(v, name: str) -> Vector:
    t = tuple(float(c) for c in v)
    if len(t) not in (2, 3):
        raise ValueError(f"{name} must have 2 or 3 components, got {len(t)}")
    return t


class _AxisAligned(_Shape):
    """What a :class:`Box` and a :class:`Tank` share: the corners ``min``/``max``."""

    min: Vector
    max: Vector

    def _check_corners(self) -> None:
        lo, hi = _vec(self.min, "min"), _vec(self.max, "max")
        if len(lo) != len(hi):
            raise ValueError(f"min and max differ in length: {lo} vs {hi}")
        if not all(a < b for a, b in zip(lo, hi, strict=True)):
            raise ValueError(f"min {lo} must be < max {hi} componentwise")
        object.__setattr__(self, "min", lo)
        object.__setattr__(self, "max", hi)

    @property
    def dim(self) -> int:
        return len(self.min)

    @property
    def lo(self) -> np.ndarray:
        """Lower corner (D,) [m]."""
        return np.array(self.min)

    @property
    def hi(self) -> np.ndarray:
        """Upper corner (D,) [m]."""
        return np.array(self.max)

    def faces(self) -> Faces:  # pragma: no cover - overridden
        raise NotImplementedError

    def _tol(self) -> float:
        return _REL_TOL * float(np.max(self.hi - self.lo))

    def _closest_and_face_normal(self, p):
        faces = self.faces()
        c, k = faces.closest(p)
        return c, faces.normal[k]


@dataclass(frozen=True)
class Box(_AxisAligned):
    """Axis-aligned solid (or fluid) box [min, max], 2D or 3D [m]."""

    min: Vector
    max: Vector

    def __post_init__(self):
        self._check_corners()

    def faces(self) -> Faces:
        """The 2D faces of the box with outward (solid → fluid) normals."""
        return box_faces(self.lo, self.hi, inward=False, skip_top=False)

    def _inside_solid(self, p):
        t = self._tol()
        return np.all((p >= self.lo - t) & (p <= self.hi + t), axis=1)

    def bounds(self, thickness=None):
        return self.lo, self.hi


@dataclass(frozen=True)
class Tank(_AxisAligned):
    """A tank whose fluid region is the box [min, max] [m]; its solid is the shell outside.

    The shell covers the sides and the floor (z = min[-1]); the side walls stop at the
    rim z = max[-1]. With ``lid`` the top is closed too. The fluid-facing surface is the
    inner box boundary minus the open top face. ``contains(p, thickness)`` is the
    square-cornered shell of that thickness (corner regions included, where the distance
    to the surface — to the inner corner or edge — is up to ``thickness * sqrt(D)``);
    without a thickness, everything outside the inner box (below the rim, if open).
    """

    min: Vector
    max: Vector
    lid: bool = False

    def __post_init__(self):
        self._check_corners()
        object.__setattr__(self, "lid", bool(self.lid))

    def faces(self) -> Faces:
        """The fluid-facing faces with normals pointing into the tank (solid → fluid)."""
        return box_faces(self.lo, self.hi, inward=True, skip_top=not self.lid)

    def _inside_solid(self, p):
        return self._in_shell(p, None)

    def _in_shell(self, p: np.ndarray, thickness: float | None) -> np.ndarray:
        t = self._tol()
        lo, hi = self.lo, self.hi
        # the hole: strictly inside laterally, above the floor, and below the lid if any
        hole_hi = hi.copy()
        if not self.lid:
            hole_hi[-1] = np.inf
        hole = np.all((p > lo + t) & (p < hole_hi - t), axis=1)
        if thickness is None:
            outer = np.ones(len(p), dtype=bool)
            if not self.lid:
                outer = p[:, -1] <= hi[-1] + t
        else:
            o_lo, o_hi = self.bounds(thickness)
            outer = np.all((p >= o_lo - t) & (p <= o_hi + t), axis=1)
        return outer & ~hole

    def contains(self, points, thickness: float | None = None) -> np.ndarray:
        """Inside the shell of the given ``thickness`` [m] (all of it if None), (n,) bool."""
        return self._in_shell(as_points(points, self.dim), thickness)

    def bounds(self, thickness=None):
        """Outer corners (D,) of the shell of ``thickness`` [m] (required here)."""
        if thickness is None:
            raise ValueError("a Tank's solid is unbounded without a shell thickness")
        lo, hi = self.lo - thickness, self.hi + thickness
        if not self.lid:
            hi[-1] = self.hi[-1]
        return lo, hi


@dataclass(frozen=True)
class Polygon(_Shape):
    """A 2D simple polygon (x, z) [m]; stored counter-clockwise whatever the input order."""

    vertices: tuple[tuple[float, float], ...]

    def __post_init__(self):
        v = np.asarray(self.vertices, dtype=np.float64)
        problem = polygon_problem(v)
        if problem is not None:
            raise ValueError(problem)
        if signed_area(v) < 0:
            v = v[::-1]
        object.__setattr__(self, "vertices", tuple((float(a), float(b)) for a, b in v))

    dim = 2

    @property
    def array(self) -> np.ndarray:
        """Vertices (m, 2), counter-clockwise."""
        return np.array(self.vertices)

    @property
    def segments(self) -> np.ndarray:
        """Edges (m, 2, 2): ``segments[k] = [v_k, v_{k+1}]`` counter-clockwise."""
        v = self.array
        return np.stack([v, np.roll(v, -1, axis=0)], axis=1)

    @property
    def edge_normals(self) -> np.ndarray:
        """Outward unit normal of each edge (m, 2) (out of the solid, into the fluid)."""
        s = self.segments
        e = s[:, 1] - s[:, 0]
        n = np.stack([e[:, 1], -e[:, 0]], axis=1)  # CCW: (dz, -dx) points outwards
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    @property
    def area(self) -> float:
        """Area [m^2] (> 0)."""
        return signed_area(self.array)

    @property
    def is_rectangle(self) -> bool:
        """The polygon is its axis-aligned bounding box (the same area, to 1e-12)."""
        lo, hi = self.bounds()
        full = float(np.prod(hi - lo))
        return abs(self.area - full) <= 1e-12 * full

    def _tol(self) -> float:
        v = self.array
        return _REL_TOL * float(np.max(v.max(axis=0) - v.min(axis=0)))

    def _closest_and_face_normal(self, p):
        s = self.segments
        c, k = closest_point_on_segments(p, s[:, 0], s[:, 1])
        return c, self.edge_normals[k]

    def _inside_solid(self, p):
        inside = points_in_polygon(p, self.array)
        on_edge = self.distance(p) <= self._tol()
        return inside | on_edge

    def bounds(self, thickness=None):
        v = self.array
        return v.min(axis=0), v.max(axis=0)


def _face_order(normals: np.ndarray) -> np.ndarray:
    """Indices sorting faces (m,) by their normals (m, D) as :func:`box_faces` orders a
    box's: by the axis the normal is nearest (x, y, z), its negative side first."""
    axis = np.argmax(np.abs(normals), axis=1)
    positive = normals[np.arange(len(normals)), axis] > 0.0
    return np.argsort(2 * axis + positive, kind="stable")


@dataclass(frozen=True)
class Prism(_Shape):
    """A 3D prism (x, y, z) [m]: the 2D polygon ``section`` (x, z) extruded across y over
    ``span`` = (y0, y1), y0 < y1.

    Its surface is the lateral faces (each edge of the section times the span, normal
    (n_x, 0, n_z) with n the edge's outward normal) and the two end caps y = y0, y1
    (normals (0, -1, 0), (0, 1, 0)). The closest surface point is the nearest of the
    faces' closest points; faces at equal distance are taken in the order of a
    :class:`Box`'s faces (:func:`_face_order`), and an axis-aligned edge's face gives the
    clamp into it, so a prism whose section is a rectangle has, bit for bit, the closest
    points and normals of the same box.
    """

    section: Polygon
    span: tuple[float, float]

    def __post_init__(self):
        if not isinstance(self.section, Polygon):
            object.__setattr__(self, "section", Polygon(self.section))
        y = tuple(float(c) for c in self.span)
        if len(y) != 2 or not np.all(np.isfinite(y)) or not y[0] < y[1]:
            raise ValueError(f"span must be [y0, y1] with y0 < y1, got {self.span}")
        object.__setattr__(self, "span", y)

    dim = 3

    @property
    def volume(self) -> float:
        """Volume [m^3]: the section's area times the span's length."""
        return self.section.area * (self.span[1] - self.span[0])

    @property
    def face_normals(self) -> np.ndarray:
        """Outward unit normals (m + 2, 3) of the lateral faces (edge order), then the
        caps y = y0 and y = y1."""
        n2 = self.section.edge_normals
        lateral = np.stack([n2[:, 0], np.zeros(len(n2)), n2[:, 1]], axis=1)
        return np.concatenate([lateral, [[0.0, -1.0, 0.0], [0.0, 1.0, 0.0]]])

    def _tol(self) -> float:
        lo, hi = self.bounds()
        return _REL_TOL * float(np.max(hi - lo))

    def _closest_and_face_normal(self, p):
        q, y = p[:, [0, 2]], p[:, 1]
        s = self.section.segments
        edge = segment_candidates(q, s[:, 0], s[:, 1])  # (n, m, 2)
        y_side = np.clip(y, *self.span)
        lateral = np.stack(
            [edge[..., 0], np.broadcast_to(y_side[:, None], edge.shape[:2]), edge[..., 1]],
            axis=2,
        )
        k2 = np.argmin(np.sum((edge - q[:, None, :]) ** 2, axis=2), axis=1)
        inside = points_in_polygon(q, self.section.array)
        foot = np.where(inside[:, None], q, edge[np.arange(len(p)), k2])  # in the section
        caps = np.stack(
            [np.stack([foot[:, 0], np.full(len(p), v), foot[:, 1]], axis=1) for v in self.span],
            axis=1,
        )  # (n, 2, 3)
        order = _face_order(self.face_normals)
        cand = np.concatenate([lateral, caps], axis=1)[:, order]
        k = np.argmin(np.sum((cand - p[:, None, :]) ** 2, axis=2), axis=1)
        return cand[np.arange(len(p)), k], self.face_normals[order][k]

    def _inside_solid(self, p):
        t = self._tol()
        across = (p[:, 1] >= self.span[0] - t) & (p[:, 1] <= self.span[1] + t)
        return across & self.section.contains(p[:, [0, 2]])

    def bounds(self, thickness=None):
        lo, hi = self.section.bounds()
        return np.array([lo[0], self.span[0], lo[1]]), np.array([hi[0], self.span[1], hi[1]])


Shape = Box | Tank | Polygon | Prism


@dataclass(frozen=True)
class ThinWall:
    """A zero-thickness wall (METHOD.md §8): ``origin + sum_k s_k edges[k]``, s_k in [0, 1].

    2D: a segment (one edge, from ``start`` to ``end``); 3D: a rectangle (two orthogonal
    edges from a corner). ``normal`` is the unit normal (2D: the edge turned clockwise,
    (dz, -dx) / |e|; 3D: e1 x e2 / |e1 x e2|); ``side`` of a point is the sign of its
    signed distance along it.
    """

    origin: Vector
    edges: tuple[Vector, ...]

    def __post_init__(self):
        o = _vec(self.origin, "origin")
        e = tuple(_vec(v, "edge") for v in self.edges)
        if len(e) != len(o) - 1 or any(len(v) != len(o) for v in e):
            raise ValueError(f"a thin wall in {len(o)}D needs {len(o) - 1} edge(s) of {len(o)}")
        lengths = [float(np.linalg.norm(v)) for v in e]
        if min(lengths) == 0.0:
            raise ValueError("a thin wall's edges must have a non-zero length")
        if len(e) == 2 and abs(float(np.dot(e[0], e[1]))) > 1e-9 * lengths[0] * lengths[1]:
            raise ValueError("a thin rectangle's two edges must be orthogonal")
        object.__setattr__(self, "origin", o)
        object.__setattr__(self, "edges", e)

    @classmethod
    def segment(cls, start, end) -> ThinWall:
        """The 2D thin wall from ``start`` to ``end`` [m]."""
        a, b = np.asarray(start, float), np.asarray(end, float)
        return cls(tuple(a), (tuple(b - a),))

    @property
    def dim(self) -> int:
        return len(self.origin)

    @property
    def edge_array(self) -> np.ndarray:
        """Edges (D-1, D) [m]."""
        return np.array(self.edges)

    @property
    def lengths(self) -> np.ndarray:
        """Edge lengths (D-1,) [m]."""
        return np.linalg.norm(self.edge_array, axis=1)

    @property
    def normal(self) -> np.ndarray:
        """Unit normal (D,)."""
        e = self.edge_array
        n = np.array([e[0, 1], -e[0, 0]]) if self.dim == 2 else np.cross(e[0], e[1])
        return n / np.linalg.norm(n)

    def corners(self) -> np.ndarray:
        """The 2 (2D) or 4 (3D) corners (m, D) [m]."""
        o, e = np.array(self.origin), self.edge_array
        if self.dim == 2:
            return np.stack([o, o + e[0]])
        return np.stack([o, o + e[0], o + e[0] + e[1], o + e[1]])

    def bounds(self, thickness=None) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corner (D,) of the box enclosing the wall [m]."""
        c = self.corners()
        return c.min(axis=0), c.max(axis=0)

    def in_plane(self, points) -> np.ndarray:
        """Coordinates s_k (n, D-1) of the points' projections, s in [0, 1] on the wall."""
        p = as_points(points, self.dim) - np.array(self.origin)
        e = self.edge_array
        return p @ e.T / np.sum(e * e, axis=1)

    def signed_distance(self, points) -> np.ndarray:
        """(p - origin) . n, (n,) [m]."""
        return (as_points(points, self.dim) - np.array(self.origin)) @ self.normal

    def closest_surface_point(self, points) -> np.ndarray:
        """Exact closest point of the wall (n, D) [m] (the clamp of s into [0, 1])."""
        s = np.clip(self.in_plane(points), 0.0, 1.0)
        return np.array(self.origin) + s @ self.edge_array

    def distance(self, points) -> np.ndarray:
        """Distance to the wall, (n,) [m]."""
        p = as_points(points, self.dim)
        return np.linalg.norm(self.closest_surface_point(p) - p, axis=1)
