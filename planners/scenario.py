"""Planning scenarios as data: contact regions, contact bodies, initial/final conditions.

A scenario file (``jaxloco.scenario/1``) describes the terrain as planar convex regions
(thesis 5.2.2: a rigid transform ``T_k^w`` given as ``RotXYZ`` angles and a translation,
an H-polygon ``A x <= b`` in the region's local x-y plane, a friction coefficient), the
contact bodies with their initial positions (5.2.3, 5.2.7), the final contact situation,
the number of trajectory pieces and the problem parameters of Table 5.2. The built-in
scenarios 1 and 2 (5.7.1) are in ``planners/scenarios/``; users write their own.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

SCENARIO_SCHEMA = "jaxloco.scenario/1"
SCENARIO_DIR = Path(__file__).parent / "scenarios"
BUILTIN = {"1": "scenario_1", "2": "scenario_2"}

_PARAMETER_KEYS = (
    "min_dt",
    "max_dt",
    "max_cop_distance",
    "min_com_to_contact_distance",
    "max_com_to_contact_distance",
    "min_inter_contact_distance",
    "max_force",
    "big_m",
    "delta_r_max",
    "com_margin_xy",
    "com_margin_z_min",
    "com_margin_z_max",
)


class ScenarioError(ValueError):
    """A scenario file or specification is malformed."""


def rot_xyz(a: float, b: float, c: float) -> np.ndarray:
    """``RotX(a) @ RotY(b) @ RotZ(c)`` (Rotations.jl ``RotXYZ``), a (3, 3) rotation matrix."""
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rz = np.array([[cc, -sc, 0], [sc, cc, 0], [0, 0, 1]])
    return rx @ ry @ rz


def polygon_vertices(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Vertices (counter-clockwise) of the bounded 2D polygon ``{x | A x <= b}``.

    Raises:
        ScenarioError: if the polygon is empty, degenerate or unbounded.
    """
    pts = []
    for i in range(len(b)):
        for j in range(i + 1, len(b)):
            m = np.array([a[i], a[j]])
            if abs(np.linalg.det(m)) < 1e-12:
                continue
            x = np.linalg.solve(m, [b[i], b[j]])
            if np.all(a @ x <= b + tol):
                pts.append(x)
    if len(pts) < 3:
        raise ScenarioError("region polygon A x <= b is empty, degenerate or unbounded")
    pts = np.unique(np.round(np.array(pts), 12), axis=0)
    centre = pts.mean(axis=0)
    # Unbounded polygons still have >= 3 vertices sometimes; check every direction is capped.
    for d in np.array([[1, 0], [0, 1], [-1, 0], [0, -1], [1, 1], [-1, -1], [1, -1], [-1, 1]]):
        if not np.any(a @ d > tol):
            raise ScenarioError("region polygon A x <= b is unbounded")
    order = np.argsort(np.arctan2(pts[:, 1] - centre[1], pts[:, 0] - centre[0]))
    pts = pts[order]
    if len(pts) < 3 or abs(_area(pts)) < 1e-10:
        raise ScenarioError("region polygon A x <= b is degenerate")
    return pts


def _area(v: np.ndarray) -> float:
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


@dataclass(frozen=True)
class Region:
    """A planar environment region E_k (5.2.2).

    Attributes:
        name: unique name.
        rotation: (3, 3) ``R_k^w``; its third column is the contact normal ``n_k``.
        translation: (3,) origin of the region frame in world (m).
        A, b: (n_h, 2), (n_h,) local polygon ``P~_k = {x | A x <= b}``.
        mu: Coulomb friction coefficient.
    """

    name: str
    rotation: np.ndarray
    translation: np.ndarray
    A: np.ndarray
    b: np.ndarray
    mu: float

    @property
    def normal(self) -> np.ndarray:
        """(3,) unit contact normal ``n_k`` (world): the third column of ``R_k^w``."""
        return self.rotation[:, 2]

    @property
    def vertices_local(self) -> np.ndarray:
        """(n, 2) vertices of ``P~_k`` in the region frame, counter-clockwise."""
        return polygon_vertices(self.A, self.b)

    @property
    def vertices_world(self) -> np.ndarray:
        """(n, 3) vertices of the region in world, counter-clockwise about :attr:`normal`."""
        v = self.vertices_local
        return (self.rotation[:, :2] @ v.T).T + self.translation

    def to_world(self, xy: np.ndarray) -> np.ndarray:
        """``T_k^w((x, y, 0))`` for local points (..., 2)."""
        return np.asarray(xy) @ self.rotation[:, :2].T + self.translation

    def to_local(self, p: np.ndarray) -> np.ndarray:
        """Region-frame coordinates (..., 3) of world points."""
        return (np.asarray(p) - self.translation) @ self.rotation


@dataclass(frozen=True)
class Contact:
    """A contact body C_j with its reference point at t = 0 (5.2.3, 5.2.7)."""

    name: str
    region: int | None
    position: np.ndarray


@dataclass(frozen=True)
class Scenario:
    """A planning problem instance (5.2), loaded from a ``jaxloco.scenario/1`` file."""

    name: str
    gravity: np.ndarray
    regions: tuple[Region, ...]
    contacts: tuple[Contact, ...]
    com0: np.ndarray
    comd0: np.ndarray
    final_regions: tuple[int | None, ...]
    final_com_velocity: np.ndarray
    final_com_acceleration: np.ndarray
    num_pieces: int
    parameters: dict
    crossover: dict | None = None
    fixed_durations: np.ndarray | None = None
    displaced_region: int | None = None
    dx_mm: float = 0.0
    source: str = ""
    raw: dict = field(default_factory=dict, repr=False, compare=False)

    def region_index(self, name: str) -> int:
        """Index of the region called ``name``; raises ScenarioError if there is none."""
        for k, r in enumerate(self.regions):
            if r.name == name:
                return k
        raise ScenarioError(f"unknown region {name!r}")

    def with_dx(self, dx_mm: float) -> Scenario:
        """The same scenario with the displaced region moved by ``dx_mm`` along world x."""
        if self.displaced_region is None:
            raise ScenarioError(f"scenario {self.name!r} names no displaced_region for --dx")
        k = self.displaced_region
        regions = list(self.regions)
        r = regions[k]
        shift = np.array([(dx_mm - self.dx_mm) * 1e-3, 0.0, 0.0])
        regions[k] = replace(r, translation=r.translation + shift)
        return replace(self, regions=tuple(regions), dx_mm=float(dx_mm))


def _get(d: dict, key: str, where: str):
    if not isinstance(d, dict) or key not in d:
        raise ScenarioError(f"{where}: missing key {key!r}")
    return d[key]


def _vec(x, n: int | None, where: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as e:
        raise ScenarioError(f"{where}: expected numbers, got {x!r}") from e
    if n is not None and a.shape != (n,):
        raise ScenarioError(f"{where}: expected {n} numbers, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ScenarioError(f"{where}: values must be finite")
    return a


def _num(x, where: str, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float) or not np.isfinite(x):
        raise ScenarioError(f"{where}: expected a finite number, got {x!r}")
    if positive and x <= 0:
        raise ScenarioError(f"{where}: must be > 0, got {x}")
    if nonneg and x < 0:
        raise ScenarioError(f"{where}: must be >= 0, got {x}")
    return float(x)


def _nonempty_list(doc: dict, key: str, source: str) -> list:
    value = _get(doc, key, source)
    if not isinstance(value, list) or not value:
        raise ScenarioError(f"{source}: {key} must be a non-empty list")
    return value


def _unique(names: list[str], what: str, source: str) -> list[str]:
    if len(set(names)) != len(names):
        raise ScenarioError(f"{source}: {what} names must be unique, got {names}")
    return names


def _in_region(region: Region, p: np.ndarray, tol: float = 1e-6) -> bool:
    q = region.to_local(p)
    return abs(q[2]) <= tol and bool(np.all(region.A @ q[:2] <= region.b + tol))


def parse_scenario(doc: dict, source: str = "<dict>") -> Scenario:
    """Validate a ``jaxloco.scenario/1`` document and build a :class:`Scenario`.

    Raises:
        ScenarioError: naming the first problem found.
    """
    if not isinstance(doc, dict):
        raise ScenarioError(f"{source}: a scenario must be a JSON object")
    if doc.get("schema") != SCENARIO_SCHEMA:
        raise ScenarioError(
            f"{source}: schema must be {SCENARIO_SCHEMA!r}, got {doc.get('schema')!r}"
        )
    name = str(_get(doc, "name", source))
    gravity = _vec(_get(doc, "gravity", source), 3, f"{source}: gravity")
    regions = []
    for k, r in enumerate(_nonempty_list(doc, "regions", source)):
        where = f"{source}: regions[{k}]"
        rn = str(_get(r, "name", where))
        ang = _vec(_get(r, "rotation_xyz", where), 3, f"{where}.rotation_xyz")
        t = _vec(_get(r, "translation", where), 3, f"{where}.translation")
        a = np.asarray(_get(r, "A", where), dtype=float)
        b = _vec(_get(r, "b", where), None, f"{where}.b")
        if a.ndim != 2 or a.shape[1] != 2 or b.shape != (a.shape[0],) or a.shape[0] < 3:
            raise ScenarioError(f"{where}: A must be (n >= 3, 2) and b (n,)")
        if not np.all(np.isfinite(a)):
            raise ScenarioError(f"{where}.A: values must be finite")
        mu = _num(_get(r, "mu", where), f"{where}.mu", nonneg=True)
        region = Region(rn, rot_xyz(*ang), t, a, b, mu)
        try:
            region.vertices_local  # noqa: B018 - validates the polygon
        except ScenarioError as e:
            raise ScenarioError(f"{where}: {e}") from None
        regions.append(region)
    names = _unique([r.name for r in regions], "region", source)
    index = {n: k for k, n in enumerate(names)}

    def region_ref(x, where):
        if x is None:
            return None
        if x not in index:
            raise ScenarioError(f"{where}: unknown region {x!r} (regions: {names})")
        return index[x]

    contacts = []
    for j, c in enumerate(_nonempty_list(doc, "contacts", source)):
        where = f"{source}: contacts[{j}]"
        cr = region_ref(_get(c, "region", where), f"{where}.region")
        pos = _vec(_get(c, "position", where), 3, f"{where}.position")
        if cr is not None and not _in_region(regions[cr], pos):
            raise ScenarioError(
                f"{where}: initial position {pos.tolist()} is not in region {names[cr]}"
            )
        contacts.append(Contact(str(_get(c, "name", where)), cr, pos))
    cnames = _unique([c.name for c in contacts], "contact", source)
    init = _get(doc, "initial", source)
    com0 = _vec(_get(init, "com", f"{source}: initial"), 3, f"{source}: initial.com")
    comd0 = _vec(
        _get(init, "com_velocity", f"{source}: initial"), 3, f"{source}: initial.com_velocity"
    )
    final = _get(doc, "final", source)
    fc = _get(final, "contacts", f"{source}: final")
    if not isinstance(fc, dict) or set(fc) != set(cnames):
        raise ScenarioError(
            f"{source}: final.contacts must map every contact {cnames} to a region or null"
        )
    final_regions = tuple(region_ref(fc[n], f"{source}: final.contacts.{n}") for n in cnames)
    fv = _vec(final.get("com_velocity", [0, 0, 0]), 3, f"{source}: final.com_velocity")
    fa = _vec(final.get("com_acceleration", [0, 0, 0]), 3, f"{source}: final.com_acceleration")
    n_p = _get(doc, "num_pieces", source)
    if isinstance(n_p, bool) or not isinstance(n_p, int) or n_p < 2:
        raise ScenarioError(f"{source}: num_pieces must be an integer >= 2, got {n_p!r}")
    params_raw = _get(doc, "parameters", source)
    params = {}
    for key in _PARAMETER_KEYS:
        params[key] = _num(
            _get(params_raw, key, f"{source}: parameters"), f"parameters.{key}", nonneg=True
        )
    for key in ("min_dt", "max_dt", "max_force", "big_m", "max_com_to_contact_distance"):
        _num(params[key], f"{source}: parameters.{key}", positive=True)
    if params["min_dt"] > params["max_dt"]:
        raise ScenarioError(f"{source}: parameters.min_dt > max_dt")
    if params["min_com_to_contact_distance"] > params["max_com_to_contact_distance"]:
        raise ScenarioError(f"{source}: min_com_to_contact_distance > max_com_to_contact_distance")
    params["allow_flight"] = bool(params_raw.get("allow_flight", False))
    crossover = params_raw.get("crossover")
    if crossover is not None:
        pair = _get(crossover, "contacts", f"{source}: parameters.crossover")
        if not isinstance(pair, list) or len(pair) != 2 or any(p not in cnames for p in pair):
            raise ScenarioError(f"{source}: parameters.crossover.contacts must name two contacts")
        crossover = {
            "contacts": [cnames.index(p) for p in pair],
            "axis": _vec(_get(crossover, "axis", "crossover"), 3, "crossover.axis").tolist(),
            "min": _num(_get(crossover, "min", "crossover"), "crossover.min"),
        }
    durations = doc.get("fixed_durations")
    if durations is not None:
        durations = _vec(durations, n_p, f"{source}: fixed_durations")
        if np.any(durations <= 0):
            raise ScenarioError(f"{source}: fixed_durations must be > 0")
    displaced = region_ref(doc.get("displaced_region"), f"{source}: displaced_region")
    return Scenario(
        name=name,
        gravity=gravity,
        regions=tuple(regions),
        contacts=tuple(contacts),
        com0=com0,
        comd0=comd0,
        final_regions=final_regions,
        final_com_velocity=fv,
        final_com_acceleration=fa,
        num_pieces=n_p,
        parameters=params,
        crossover=crossover,
        fixed_durations=durations,
        displaced_region=displaced,
        source=source,
        raw=doc,
    )


def load_scenario(spec: str | Path, dx_mm: float = 0.0) -> Scenario:
    """Load a built-in scenario (``"1"``, ``"2"``, ``"scenario_1"``) or a scenario file.

    Args:
        spec: built-in number/name or a path to a ``jaxloco.scenario/1`` JSON file.
        dx_mm: displacement of the scenario's ``displaced_region`` along world x (mm),
            the Δx of Table 5.4.

    Raises:
        ScenarioError: unreadable or malformed file.
    """
    spec = str(spec)
    name = BUILTIN.get(spec, spec)
    path = SCENARIO_DIR / f"{name}.json"
    if not path.is_file():
        path = Path(spec)
    if not path.is_file():
        raise ScenarioError(f"no such scenario: {spec!r} (built-ins: 1, 2; or a JSON file path)")
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ScenarioError(f"{path}: cannot read scenario JSON: {e}") from None
    scenario = parse_scenario(doc, source=str(path))
    _num(dx_mm, "dx_mm")
    return scenario.with_dx(dx_mm) if dx_mm else scenario
