"""Public detector API: cylinders in, collision reports out."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

from microservo._validation import check_array, check_finite_scalar, check_nonnegative, check_positive, check_unit_vector, check_vector, check_vectors
from pipeline.collision._exact import FEATURE_NAMES, SCRATCH_LEN, signed_distance
from pipeline.collision._paper import N_PARAMS, PARAM_NAMES, paper_case

__all__ = [
    "axis_from_image_angles",
    "Cylinder",
    "CollisionReport",
    "BatchReport",
    "detect",
    "detect_batch",
    "detect_many",
    "TOUCH_TOL_UM",
    "PERP_TOL",
]

#: Band (µm) around zero in which the paper's "Δ = 0" tests (cases 2, 4, 10)
#: hold: the rig's 0.5 µm stage resolution.  Table I's touching rows sit
#: within 0.3 µm of zero because its inputs are rounded to 1 µm.
TOUCH_TOL_UM = 0.5
#: |Δ1| at or below which the axes count as perpendicular (cases 9-11):
#: sin(0.1 degree), the resolution of the paper's image angles.
PERP_TOL = math.sin(math.radians(0.1))



def axis_from_image_angles(phi_i_rad: float, phi_j_rad: float, *, up: bool) -> np.ndarray:
    """Unit axis from its image angles in cameras i and j, DESIGN.md's convention.

    The axis line is ``normalize(tan phi_i, tan phi_j, 1)`` (camera i looks
    along y, j along x, both with v up as in the paper's Table I).  It is
    oriented upwards (``up=True``, b's body above its end disk) or downwards
    (a's body below its disk).  A horizontal axis (both angles at +-90
    degrees) keeps the direction the tangents give as the angles approach
    +-90 degrees from inside (-90 degrees gives -x or -y).

    Parameters
    ----------
    phi_i_rad, phi_j_rad : float
        Angle of the axis from the image's horizontal axis (rad).
    up : bool
        Orientation of a non-horizontal axis.

    Returns
    -------
    ndarray, shape (3,)
    """
    v = np.array([math.tan(check_finite_scalar(phi_i_rad, "phi_i_rad")), math.tan(check_finite_scalar(phi_j_rad, "phi_j_rad")), 1.0])
    v /= np.linalg.norm(v)
    if abs(v[2]) > 1e-9 and (v[2] > 0) != up:
        v = -v
    return v


@dataclass(frozen=True)
class Cylinder:
    """A semi-infinite solid cylinder: an end disk and a body running from it along ``axis``.

    Parameters
    ----------
    end_center_um : array_like, shape (3,)
        Centre of the end disk that faces the other object (µm, world).
    axis : array_like, shape (3,)
        Direction from the end disk into the body; normalised on construction.
    diameter_um : float
        Diameter (µm), > 0.  Inflate it here for a safety margin (the paper
        uses 1.5 mm for a 985 µm part).
    """

    end_center_um: np.ndarray
    axis: np.ndarray
    diameter_um: float

    def __post_init__(self):
        object.__setattr__(self, "end_center_um", check_vector(self.end_center_um, "end_center_um"))
        object.__setattr__(self, "axis", check_unit_vector(self.axis, "axis"))
        object.__setattr__(self, "diameter_um", check_positive(self.diameter_um, "diameter_um"))
        # detect() hands the kernel one packed array per cylinder: cheap to dispatch
        object.__setattr__(self, "_packed", np.concatenate([self.end_center_um, self.axis, [self.diameter_um]]))

    @classmethod
    def _of_finite(cls, end_center_um: tuple[float, ...], axis: tuple[float, ...], diameter_um: float) -> Cylinder:
        """The cylinder of a message's fields (tuples of 3 finite floats, checked when the message was built): the
        constructor without :func:`check_vector`'s checks, the axis normalised as :func:`check_unit_vector` does it (the
        same numbers); a zero axis and the diameter are checked as the constructor checks them.  The end centre and the
        axis are views of the packed array."""
        v = np.array(axis, dtype=np.float64)
        norm = math.sqrt(v.dot(v))  # check_unit_vector's
        if not norm > 1e-300:
            raise ValueError(f"axis: expected a non-zero direction, got {v.tolist()}")
        diameter = check_positive(diameter_um, "diameter_um")
        packed = np.array([*end_center_um, *(v / norm).tolist(), diameter], dtype=np.float64)
        cylinder = object.__new__(cls)
        cylinder.__dict__.update(end_center_um=packed[:3], axis=packed[3:6], diameter_um=diameter, _packed=packed)
        return cylinder


@dataclass(frozen=True)
class CollisionReport:
    """The detector's result for one pair (a, b).

    Attributes
    ----------
    case : int
        The paper's case, 1..11 (Fig. 5).  A diagnostic: ``contact`` and
        ``clearance_um`` come from exact geometry.
    contact : bool
        The bodies touch or overlap (``clearance_um <= 0``).
    clearance_um : float
        Euclidean distance between the bodies when apart (> 0); minus the
        penetration depth (the shortest translation of b that separates
        them) in contact.
    contact_point_um : ndarray, shape (3,), or None
        In contact: the point of a's surface deepest inside b along
        ``normal`` (the touching point when they just touch), relative to a's
        end centre, world axes.  None when apart.
    params : dict
        The paper's Δ parameters computed on the way (``'delta1'`` ..
        ``'delta12'``), only those Fig. 5's procedure reaches (a view of
        ``deltas``).
    deltas : ndarray, shape (12,)
        Δ1..Δ12, NaN for those not reached.
    normal : ndarray, shape (3,)
        Unit direction from a to b along which the distance (or depth) is
        measured: moving b along it increases the clearance at unit rate.
    witness_a_um, witness_b_um : ndarray, shape (3,)
        Points on a's and b's surfaces (world µm): the closest points when
        apart, the deepest points along ``normal`` in contact.
    feature_a, feature_b : str
        ``'face'``, ``'rim'`` or ``'lateral'``: where the witness lies.
    """

    case: int
    contact: bool
    clearance_um: float
    contact_point_um: np.ndarray | None
    deltas: np.ndarray = field(repr=False)
    normal: np.ndarray = field(repr=False)
    witness_a_um: np.ndarray = field(repr=False)
    witness_b_um: np.ndarray = field(repr=False)
    feature_a: str = field(repr=False)
    feature_b: str = field(repr=False)

    @property
    def params(self) -> dict:
        return _params(self.deltas)

    @classmethod
    def _from_kernel(cls, case: int, contact: bool, clearance_um: float, fa: int, fb: int, vectors: np.ndarray) -> CollisionReport:
        # detect()'s fast path: the kernel's values are valid and typed, so no frozen-dataclass
        # __init__ (its per-field object.__setattr__ was a third of a query); the array fields
        # are views of ``vectors`` (_VECTOR_FIELDS), cut when first read (__getattr__)
        report = object.__new__(cls)
        object.__setattr__(report, "__dict__", {
            "case": case, "contact": contact, "clearance_um": clearance_um,
            "feature_a": FEATURE_NAMES[fa], "feature_b": FEATURE_NAMES[fb], "_vectors": vectors,
        })
        return report

    def __getattr__(self, name: str):
        # reached only for a field not in __dict__: one of _from_kernel's array fields, not yet read
        cut = _VECTOR_FIELDS.get(name)
        vectors = self.__dict__.get("_vectors")
        if cut is None or vectors is None:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        value = None if name == "contact_point_um" and not self.contact else vectors[cut]
        self.__dict__[name] = value
        return value

    def to_dict(self) -> dict:
        """JSON-ready fields: arrays become lists, the contact point ``None`` when apart."""
        return {
            "case": self.case,
            "contact": self.contact,
            "clearance_um": self.clearance_um,
            "contact_point_um": None if self.contact_point_um is None else self.contact_point_um.tolist(),
            "params": self.params,
            "normal": self.normal.tolist(),
            "witness_a_um": self.witness_a_um.tolist(),
            "witness_b_um": self.witness_b_um.tolist(),
            "feature_a": self.feature_a,
            "feature_b": self.feature_b,
        }


@dataclass(frozen=True)
class BatchReport:
    """:class:`CollisionReport` fields for N pairs, as arrays.

    ``case`` (N,) int, ``contact`` (N,) bool, ``clearance_um`` (N,),
    ``contact_point_um`` (N, 3) with NaN rows where apart, ``normal``,
    ``witness_a_um``, ``witness_b_um`` (N, 3), ``deltas`` (N, 12) with NaN for
    parameters not reached, ``feature_a``/``feature_b`` (N,) int codes into
    ``('face', 'rim', 'lateral')``.  ``report[k]`` is pair k's
    :class:`CollisionReport`.
    """

    case: np.ndarray
    contact: np.ndarray
    clearance_um: np.ndarray
    contact_point_um: np.ndarray
    normal: np.ndarray = field(repr=False)
    witness_a_um: np.ndarray = field(repr=False)
    witness_b_um: np.ndarray = field(repr=False)
    deltas: np.ndarray = field(repr=False)
    feature_a: np.ndarray = field(repr=False)
    feature_b: np.ndarray = field(repr=False)

    def __len__(self) -> int:
        return self.case.shape[0]

    def __getitem__(self, k: int) -> CollisionReport:
        contact = bool(self.contact[k])
        return CollisionReport(
            case=int(self.case[k]),
            contact=contact,
            clearance_um=float(self.clearance_um[k]),
            contact_point_um=self.contact_point_um[k].copy() if contact else None,
            deltas=self.deltas[k].copy(),
            normal=self.normal[k].copy(),
            witness_a_um=self.witness_a_um[k].copy(),
            witness_b_um=self.witness_b_um[k].copy(),
            feature_a=FEATURE_NAMES[self.feature_a[k]],
            feature_b=FEATURE_NAMES[self.feature_b[k]],
        )


#: Where :meth:`CollisionReport._from_kernel`'s array fields lie in the kernel's vector output
#: (:func:`_pair_packed`); ``contact_point_um`` is None when apart.
_VECTOR_FIELDS = {
    "contact_point_um": slice(0, 3),
    "normal": slice(3, 6),
    "witness_a_um": slice(6, 9),
    "witness_b_um": slice(9, 12),
    "deltas": slice(12, 12 + N_PARAMS),
}
_N_VECTORS = 12 + N_PARAMS


def _params(deltas: np.ndarray) -> dict:
    return {name: v for name, v in zip(PARAM_NAMES, deltas.tolist()) if v == v}  # v == v: not NaN


@njit(cache=True)
def _pair(ca, da, dia_a, cb, db, dia_b, touch_tol, perp_tol, paper_literal, scratch, deltas, contact_only=0):
    """One pair: the paper's case and Δs, then exact (or the paper's) contact; only the contact if ``contact_only``."""
    if contact_only:
        sd, w, p, q, fa, fb = signed_distance(ca, da, 0.5 * dia_a, cb, db, 0.5 * dia_b, scratch, 1)
        return 0, sd <= 0.0, sd, (math.nan, math.nan, math.nan), w, p, q, fa, fb
    case, lit_contact, lit_xc = paper_case(ca, da, dia_a, cb, db, dia_b, touch_tol, perp_tol, deltas)
    sd, w, p, q, fa, fb = signed_distance(ca, da, 0.5 * dia_a, cb, db, 0.5 * dia_b, scratch, 0)
    if paper_literal:
        contact = lit_contact
        xc = lit_xc
    else:
        contact = sd <= 0.0
        xc = (p[0] - ca[0], p[1] - ca[1], p[2] - ca[2]) if contact else (math.nan, math.nan, math.nan)
    return case, contact, sd, xc, w, p, q, fa, fb


@njit(cache=True)
def _pair_packed(pa, pb, touch_tol, perp_tol, paper_literal, out):
    """:func:`_pair` for :func:`detect` on packed cylinders (centre, axis, diameter).

    Returns case, contact, clearance, feature a and feature b, and fills
    ``out`` (shape (``_N_VECTORS``,), from the caller: an array handed back
    from compiled code costs more than the whole search of most pairs) with
    the contact point, normal, witness a and witness b (3 each), then
    Δ1..Δ12 (``_VECTOR_FIELDS``).
    """
    r = _pair(
        (pa[0], pa[1], pa[2]), (pa[3], pa[4], pa[5]), pa[6],
        (pb[0], pb[1], pb[2]), (pb[3], pb[4], pb[5]), pb[6],
        touch_tol, perp_tol, paper_literal, np.empty(SCRATCH_LEN), out[12:],
    )
    for j in range(3):
        out[j] = r[3][j]
        out[3 + j] = r[4][j]
        out[6 + j] = r[5][j]
        out[9 + j] = r[6][j]
    return r[0], r[1], r[2], r[7], r[8]


@njit(cache=True, parallel=True)
def _batch(ca, da, na, dia_a, cb, db, nb, dia_b, touch_tol, perp_tol, paper_literal, contact_only, case, contact, sd, xc, w, p, q, fa, fb, deltas):
    """All pairs, in chunks over the threads; the axes ``da``, ``db`` are divided by their norms ``na``, ``nb`` here
    (the same division numpy's would be, without its (N, 3) temporaries on one thread)."""
    n = ca.shape[0]
    chunk = 256
    for c in prange((n + chunk - 1) // chunk):
        scratch = np.empty(SCRATCH_LEN)
        for k in range(c * chunk, min(n, (c + 1) * chunk)):
            r = _pair(
                (ca[k, 0], ca[k, 1], ca[k, 2]),
                (da[k, 0] / na[k], da[k, 1] / na[k], da[k, 2] / na[k]),
                dia_a[k],
                (cb[k, 0], cb[k, 1], cb[k, 2]),
                (db[k, 0] / nb[k], db[k, 1] / nb[k], db[k, 2] / nb[k]),
                dia_b[k],
                touch_tol,
                perp_tol,
                paper_literal,
                scratch,
                deltas[k],
                contact_only,
            )
            case[k] = r[0]
            contact[k] = r[1]
            sd[k] = r[2]
            for j in range(3):
                xc[k, j] = r[3][j]
                w[k, j] = r[4][j]
                p[k, j] = r[5][j]
                q[k, j] = r[6][j]
            fa[k] = r[7]
            fb[k] = r[8]


def detect(
    a: Cylinder,
    b: Cylinder,
    *,
    touch_tol_um: float = TOUCH_TOL_UM,
    perp_tol: float = PERP_TOL,
    paper_literal: bool = False,
) -> CollisionReport:
    """Detect collision between cylinder ``a`` (its end disk is the projection plane) and ``b``.

    Parameters
    ----------
    a, b : Cylinder
        Semi-infinite cylinders (DESIGN.md's convention).
    touch_tol_um : float, optional
        Band around zero for the paper's "Δ = 0" cases 2, 4 and 10.
    perp_tol : float, optional
        |Δ1| at or below which the axes count as perpendicular (cases 9-11).
    paper_literal : bool, optional
        Report the paper's own contact decision and contact point (eqs. (7)-
        (34)) instead of exact geometry; ``case``, ``params`` and
        ``clearance_um`` (exact, the paper has none) are unchanged.

    Returns
    -------
    CollisionReport

    Notes
    -----
    The case number and Δ1..Δ12 follow the paper's procedure (Fig. 5,
    eqs. (1)-(34)); contact, clearance, contact point and witness points
    come from the exact signed distance of :mod:`pipeline.collision._exact`.
    """
    if not isinstance(a, Cylinder):
        raise ValueError(f"a: expected a Cylinder, got {type(a).__name__}")
    if not isinstance(b, Cylinder):
        raise ValueError(f"b: expected a Cylinder, got {type(b).__name__}")
    if touch_tol_um is not TOUCH_TOL_UM or perp_tol is not PERP_TOL:
        touch_tol_um, perp_tol = _check_tols(touch_tol_um, perp_tol)
    vectors = np.empty(_N_VECTORS)
    # an int, not a bool: numba dispatches bool arguments through its slow literal path
    case, contact, clearance_um, fa, fb = _pair_packed(a._packed, b._packed, touch_tol_um, perp_tol, int(bool(paper_literal)), vectors)
    return CollisionReport._from_kernel(case, contact, clearance_um, fa, fb, vectors)


def detect_batch(
    a_end_centers,
    a_axes,
    a_diameters,
    b_end_centers,
    b_axes,
    b_diameters,
    *,
    touch_tol_um: float = TOUCH_TOL_UM,
    perp_tol: float = PERP_TOL,
    paper_literal: bool = False,
    need: str = "report",
) -> BatchReport:
    """:func:`detect` for N pairs at once, in parallel over the machine's cores.

    Parameters
    ----------
    a_end_centers, b_end_centers : array_like, shape (N, 3) or (3,)
        End centres (µm); a single row is broadcast.
    a_axes, b_axes : array_like, shape (N, 3) or (3,)
        Axes, normalised here.
    a_diameters, b_diameters : array_like, shape (N,) or scalar
        Diameters (µm), > 0.
    need : {'report', 'contact'}, optional
        ``'contact'``: only ``contact`` is computed, exactly, with certified
        early exits (a separating direction, or a point inside both bodies)
        and no penetration depth or paper's case; every other field is NaN
        (``case`` 0, features -1).

    Returns
    -------
    BatchReport
    """
    if need not in ("report", "contact"):
        raise ValueError(f"need: expected 'report' or 'contact', got {need!r}")
    touch_tol_um, perp_tol = _check_tols(touch_tol_um, perp_tol)
    args = {
        "a_end_centers": check_vectors(a_end_centers, "a_end_centers"),
        "a_axes": check_vectors(a_axes, "a_axes"),
        "a_diameters": _scalars(a_diameters, "a_diameters"),
        "b_end_centers": check_vectors(b_end_centers, "b_end_centers"),
        "b_axes": check_vectors(b_axes, "b_axes"),
        "b_diameters": _scalars(b_diameters, "b_diameters"),
    }
    sizes = {name: len(v) for name, v in args.items() if len(v) != 1}
    n = max(sizes.values(), default=1)
    for name, size in sizes.items():
        if size != n:
            raise ValueError(f"{name}: expected {n} rows to match the other arguments, got {size}")
    norms = {}
    for name in ("a_axes", "b_axes"):
        norms[name] = np.sqrt(np.einsum("ij,ij->i", args[name], args[name]))  # a third of np.linalg.norm's time
        if np.any(norms[name] == 0.0):
            raise ValueError(f"{name}: expected non-zero directions, got a zero row at index {int(np.argmin(norms[name]))}")
    for name in ("a_diameters", "b_diameters"):
        if np.any(args[name] <= 0.0):
            k = int(np.argmin(args[name]))
            raise ValueError(f"{name}: expected numbers > 0, got {args[name][k]} at index {k}")
    ca, da, dia_a, cb, db, dia_b, na, nb = (
        np.ascontiguousarray(np.broadcast_to(v, (n,) + v.shape[1:])) for v in (*args.values(), norms["a_axes"], norms["b_axes"])
    )
    return _run_batch(ca, da, na, dia_a, cb, db, nb, dia_b, touch_tol_um, perp_tol, paper_literal, need == "contact")


def _run_batch(ca, da, na, dia_a, cb, db, nb, dia_b, touch_tol_um, perp_tol, paper_literal, contact_only=False) -> BatchReport:
    """The compiled batch on validated, contiguous (N, 3) and (N,) arrays; the axes ``da / na``, ``db / nb``."""
    n = ca.shape[0]
    case = np.empty(n, np.int64)
    contact = np.empty(n, np.bool_)
    sd = np.empty(n)
    xc, w, p, q = (np.empty((n, 3)) for _ in range(4))
    fa = np.empty(n, np.int64)
    fb = np.empty(n, np.int64)
    deltas = np.empty((n, N_PARAMS))
    _batch(
        ca, da, na, dia_a, cb, db, nb, dia_b, touch_tol_um, perp_tol, int(bool(paper_literal)), int(contact_only),
        case, contact, sd, xc, w, p, q, fa, fb, deltas,
    )
    if contact_only:
        # the kernel's bounds and their directions: not a report, so not handed out
        for arr in (sd, xc, w, p, q, deltas):
            arr.fill(np.nan)
        fa.fill(-1)
        fb.fill(-1)
    return BatchReport(case, contact, sd, xc, w, p, q, deltas, fa, fb)


def detect_many(cylinders, **options) -> dict[tuple[int, int], CollisionReport]:
    """All N(N-1)/2 pairs of ``cylinders``, as the paper's section II-D extension.

    The pair ``(i, j)``, ``i < j``, is detected on cylinder i's end plane
    (cylinder i plays a).  ``options`` are :func:`detect`'s keywords.

    Returns
    -------
    dict
        ``{(i, j): CollisionReport}``.
    """
    cylinders = list(cylinders)
    for k, c in enumerate(cylinders):
        if not isinstance(c, Cylinder):
            raise ValueError(f"cylinders[{k}]: expected a Cylinder, got {type(c).__name__}")
    pairs = [(i, j) for i in range(len(cylinders)) for j in range(i + 1, len(cylinders))]
    if not pairs:
        return {}
    touch_tol_um, perp_tol = _check_tols(options.pop("touch_tol_um", TOUCH_TOL_UM), options.pop("perp_tol", PERP_TOL))
    paper_literal = options.pop("paper_literal", False)
    if options:
        raise ValueError(f"options: expected touch_tol_um, perp_tol or paper_literal, got {sorted(options)}")
    ia, ib = (np.array(x) for x in zip(*pairs))
    centers = np.array([c.end_center_um for c in cylinders])
    axes = np.array([c.axis for c in cylinders])
    dias = np.array([c.diameter_um for c in cylinders])
    # the cylinders are validated already: straight to the kernel, on their exact floats
    ones = np.ones(len(pairs))  # unit axes already: divided by 1, exactly
    batch = _run_batch(centers[ia], axes[ia], ones, dias[ia], centers[ib], axes[ib], ones, dias[ib], touch_tol_um, perp_tol, paper_literal)
    return {pair: batch[k] for k, pair in enumerate(pairs)}


def _scalars(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = arr[None]
    return check_array(arr, name, (None,))


def _check_tols(touch_tol_um, perp_tol) -> tuple[float, float]:
    touch = check_nonnegative(touch_tol_um, "touch_tol_um")
    perp = check_nonnegative(perp_tol, "perp_tol")
    if perp >= 1.0:
        raise ValueError(f"perp_tol: expected a number in [0, 1), got {perp}")
    return touch, perp
