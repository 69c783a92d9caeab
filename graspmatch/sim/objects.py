"""Procedural household objects with a part label on every face.

Each object is built from solid pieces with manifold3d (union of the pieces
that add material, minus the pieces that hollow it out). Every piece is marked
as an original mesh, so after the booleans each triangle of the result still
knows which piece it came from, and so which part ("body", "handle", "rim",
"spout") it belongs to: the labels are exact, not guessed from distances.

Object frame: z up, origin at the centre of the bottom face, so the object
stands on the plane z = 0. Lengths in metres, densities in kg/m^3.

The catalogue mirrors the household objects of the grasp-template experiments:
three objects to learn from (:data:`TRAINING_OBJECTS`) and six to generalise
to (:data:`NOVEL_OBJECTS`). Objects of the same kind ("mug", "pan") differ by
their shape parameters only, so a tall mug and a squat mug share parts but not
proportions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Callable

import numpy as np

from graspmatch.exceptions import InputError

if TYPE_CHECKING:
    import trimesh

__all__ = [
    "NOVEL_OBJECTS",
    "TRAINING_OBJECTS",
    "SimObject",
    "list_objects",
    "make_object",
    "object_parameters",
    "part_mesh",
]

TRAINING_OBJECTS = ("mug-tall", "container", "pot")
NOVEL_OBJECTS = ("mug-squat", "box", "funnel", "frying-pan", "watering-can", "plate")

# A small overlap so that pieces meant to touch overlap instead, and cutting
# pieces poke out of the surface they open (no coplanar faces left to chance).
_EPS = 1e-4


@dataclass(frozen=True, eq=False)
class SimObject:
    """A rigid object with a watertight mesh and a part label per face.

    Attributes
    ----------
    name : str
        Catalogue name, e.g. ``"mug-tall"``.
    kind : str
        Shape family, e.g. ``"mug"``; objects of one kind share part names.
    mesh : trimesh.Trimesh
        Watertight surface in the object frame (metres), outward normals.
    face_parts : ndarray of int64, shape (F,)
        Index into ``part_names`` for every face of ``mesh``.
    part_names : tuple of str
        Names of the parts; ``"body"`` is always first.
    density : float
        Density in kg/m^3. For closed objects that are hollow in reality (box,
        watering can) it is the bulk density: real mass over enclosed volume.
    mass : float
        Mass in kg (density times enclosed volume).
    T_obj_com : ndarray, shape (4, 4)
        Centre-of-mass frame in the object frame (axes parallel to the object's).
    inertia_com : ndarray, shape (3, 3)
        Inertia tensor about the centre of mass, object axes, kg m^2.
    symmetry : str
        ``"z"`` if the object is unchanged by any rotation about its z axis,
        ``"zN"`` (e.g. ``"z4"``, the square container) if by turns of 360/N degrees
        (its yaw cannot be observed), else ``"none"``.
    params : Mapping
        The shape parameters the object was built from (metres, degrees where
        the name ends in ``_deg``).
    """

    name: str
    kind: str
    mesh: trimesh.Trimesh
    face_parts: np.ndarray
    part_names: tuple
    density: float
    mass: float
    T_obj_com: np.ndarray
    inertia_com: np.ndarray
    symmetry: str
    params: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))

    @property
    def com_obj(self) -> np.ndarray:
        """Centre of mass in the object frame, shape (3,), metres."""
        return self.T_obj_com[:3, 3].copy()

    @property
    def volume(self) -> float:
        """Enclosed volume in m^3."""
        return float(self.mesh.volume)

    @property
    def extents(self) -> np.ndarray:
        """Axis-aligned size in the object frame, shape (3,), metres."""
        return np.asarray(self.mesh.extents, dtype=np.float64)

    def part_index(self, part_name: str) -> int:
        """Index of ``part_name`` in :attr:`part_names`.

        Raises
        ------
        InputError
            If the object has no such part.
        """
        try:
            return self.part_names.index(part_name)
        except ValueError:
            raise InputError(
                f"Expected a part of {self.name!r}, one of {self.part_names}, "
                f"got {part_name!r}"
            ) from None


# --------------------------------------------------------------------------
# Geometry helpers (manifold3d at the edge)
#
# The segment counts are passed by position: manifold3d 4 renamed the keyword
# ``circular_segments`` to ``quality`` and kept the order, so positional calls
# read the same on 3.x and 4.x.


def _manifold():
    import manifold3d

    return manifold3d


def _frustum(z0: float, z1: float, r0: float, r1: float, segments: int):
    """Solid cone frustum between heights z0 < z1 with radii r0 (at z0) and r1 (at z1)."""
    m = _manifold().Manifold
    return m.cylinder(z1 - z0, r0, r1, segments).translate((0.0, 0.0, z0))


def _rounded_box(width: float, depth: float, z0: float, z1: float, corner: float, segments: int):
    """Solid box of footprint width x depth centred on the z axis, vertical edges rounded."""
    mf = _manifold()
    if corner <= 0.0:
        section = mf.CrossSection.square((width, depth), center=True)
    else:
        section = mf.CrossSection.square(
            (width - 2.0 * corner, depth - 2.0 * corner), center=True
        ).offset(corner, mf.JoinType.Round, 2.0, segments)
    return mf.Manifold.extrude(section, z1 - z0).translate((0.0, 0.0, z0))


def _affine(m, T: np.ndarray):
    return m.transform(np.ascontiguousarray(T[:3, :4], dtype=np.float64))


def _rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    T = np.eye(4)
    T[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    return T


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    return T


def _translation(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _loop_handle(span: float, reach: float, thickness: float, segments: int):
    """Half-ring handle in the xz plane, bulging towards +x.

    Its two flat ends lie in the plane x = 0 at z = +-span/2 (centre line), so
    placing the plane x = 0 inside a wall anchors the handle there. ``reach``
    is how far the centre line of the bar goes out along +x; the bar's
    cross-section is a circle of diameter ``thickness`` (stretched along x
    where the ring is stretched).
    """
    mf = _manifold()
    major = 0.5 * span
    ring = mf.CrossSection.circle(0.5 * thickness, 16).translate((major, 0.0))
    half = mf.Manifold.revolve(ring, segments, 180.0)
    # revolve gives the half in y >= 0 of the xy plane; map y -> x, x -> z, z -> -y
    R = np.eye(4)
    R[:3, :3] = [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]
    S = np.diag([reach / major, 1.0, 1.0, 1.0])
    return _affine(half, S @ R)


def _bar_handle(length: float, width: float, thickness: float, tilt: float):
    """Straight bar from the origin along +x, rising by ``tilt`` radians.

    The bar's inner end face is centred on the origin; width along y,
    thickness along the bar's normal in the xz plane, rounded long edges.
    """
    mf = _manifold()
    r = 0.35 * min(width, thickness)
    section = mf.CrossSection.square(
        (thickness - 2.0 * r, width - 2.0 * r), center=True
    ).offset(r, mf.JoinType.Round, 2.0, 16)
    bar = mf.Manifold.extrude(section, length)  # along +z, section x -> thickness
    # rotate +z onto +x (section x becomes -z), then tilt the outer end up
    return _affine(bar, _rot_y(-tilt) @ _rot_y(0.5 * math.pi))


# --------------------------------------------------------------------------
# Shape families: each returns (adds, cuts), lists of (manifold, part name)


def _mug(p: dict) -> tuple[list, list]:
    R, H, w, b, rim = p["radius"], p["height"], p["wall"], p["bottom"], p["rim_height"]
    n = int(p["segments"])
    adds = [
        (_frustum(0.0, H - rim, R, R, n), "body"),
        (_frustum(H - rim - _EPS, H, R, R, n), "rim"),
    ]
    handle = _loop_handle(p["handle_span"], p["handle_reach"], p["handle_thickness"], 36)
    zc = p["handle_center"] * H
    adds.append((_affine(handle, _translation(R - 0.5 * w, 0.0, zc)), "handle"))
    cuts = [
        (_frustum(b, H - rim, R - w, R - w, n), "body"),
        (_frustum(H - rim - _EPS, H + 0.01, R - w, R - w, n), "rim"),
    ]
    return adds, cuts


def _mug_check(p: dict) -> None:
    _require(p, "wall", p["wall"] < 0.5 * p["radius"], "less than half the radius")
    _require(p, "bottom", p["bottom"] < p["height"] - p["rim_height"], "below the rim")
    top = p["handle_center"] * p["height"] + 0.5 * (p["handle_span"] + p["handle_thickness"])
    low = p["handle_center"] * p["height"] - 0.5 * (p["handle_span"] + p["handle_thickness"])
    _require(p, "handle_span", low > 0.0 and top < p["height"], "a handle between base and top")


def _container(p: dict) -> tuple[list, list]:
    W, D, H = p["width"], p["depth"], p["height"]
    w, b, rim, c = p["wall"], p["bottom"], p["rim_height"], p["corner_radius"]
    n = int(p["segments"])
    adds = [
        (_rounded_box(W, D, 0.0, H - rim, c, n), "body"),
        (_rounded_box(W, D, H - rim - _EPS, H, c, n), "rim"),
    ]
    ci = max(c - w, 0.0)
    cuts = [
        (_rounded_box(W - 2 * w, D - 2 * w, b, H - rim, ci, n), "body"),
        (_rounded_box(W - 2 * w, D - 2 * w, H - rim - _EPS, H + 0.01, ci, n), "rim"),
    ]
    return adds, cuts


def _container_check(p: dict) -> None:
    _require(p, "wall", 2 * p["wall"] < min(p["width"], p["depth"]), "less than half the width")
    _require(p, "corner_radius", 2 * p["corner_radius"] < min(p["width"], p["depth"]),
             "less than half the width")


def _box(p: dict) -> tuple[list, list]:
    return [(_rounded_box(p["width"], p["depth"], 0.0, p["height"], p["corner_radius"],
                          int(p["segments"])), "body")], []


def _box_check(p: dict) -> None:
    _require(p, "corner_radius", 2 * p["corner_radius"] < min(p["width"], p["depth"]),
             "less than half the width")


def _pan(p: dict) -> tuple[list, list]:
    R0, R1, H = p["radius_bottom"], p["radius_top"], p["height"]
    w, b, rim = p["wall"], p["bottom"], p["rim_height"]
    n = int(p["segments"])

    def r_at(z):
        return R0 + (R1 - R0) * z / H

    # radial offset giving a wall of normal thickness w on the flared side
    dr = w * math.hypot(1.0, (R1 - R0) / H)
    zr = H - rim
    adds = [
        (_frustum(0.0, zr, R0, r_at(zr), n), "body"),
        (_frustum(zr - _EPS, H, r_at(zr - _EPS), R1, n), "rim"),
    ]
    z_top = H + 0.01
    cuts = [
        (_frustum(b, zr, r_at(b) - dr, r_at(zr) - dr, n), "body"),
        (_frustum(zr - _EPS, z_top, r_at(zr - _EPS) - dr, r_at(z_top) - dr, n), "rim"),
    ]
    tilt = math.radians(p["handle_tilt_deg"])
    t = p["handle_thickness"]
    zc = zr - p["handle_drop"] - 0.5 * t
    bar = _bar_handle(p["handle_length"], p["handle_width"], t, tilt)
    adds.append((_affine(bar, _translation(r_at(zc) - 0.5 * w, 0.0, zc)), "handle"))
    return adds, cuts


def _pan_check(p: dict) -> None:
    _require(p, "wall", p["wall"] < 0.5 * p["radius_bottom"], "less than half the radius")
    _require(p, "bottom", p["bottom"] < p["height"] - p["rim_height"], "below the rim")
    zc = p["height"] - p["rim_height"] - p["handle_drop"] - 0.5 * p["handle_thickness"]
    _require(p, "handle_drop", zc - 0.5 * p["handle_thickness"] > 0.0, "a handle above the base")


def _funnel(p: dict) -> tuple[list, list]:
    # stands on its mouth, stem up: the stable way a funnel is put down
    Rm, rs, hc, L = p["mouth_radius"], p["stem_radius"], p["cone_height"], p["stem_length"]
    w, rim = p["wall"], p["rim_height"]
    n = int(p["segments"])

    def r_at(z):
        return Rm + (rs - Rm) * z / hc

    dr = w * math.hypot(1.0, (Rm - rs) / hc)
    r_in = rs - w
    # height where the inner cone meets the stem bore
    z_meet = (Rm - dr - r_in) * hc / (Rm - rs)
    adds = [
        (_frustum(0.0, rim, Rm, r_at(rim), n), "rim"),
        (_frustum(rim - _EPS, hc, r_at(rim - _EPS), rs, n), "body"),
        (_frustum(hc - _EPS, hc + L, rs, rs, 32), "spout"),
    ]
    cuts = [
        (_frustum(-0.01, rim, r_at(-0.01) - dr, r_at(rim) - dr, n), "rim"),
        (_frustum(rim - _EPS, z_meet, r_at(rim - _EPS) - dr, r_in, n), "body"),
        (_frustum(min(z_meet, hc) - _EPS, hc + L + 0.01, r_in, r_in, 32), "spout"),
    ]
    return adds, cuts


def _funnel_check(p: dict) -> None:
    _require(p, "stem_radius", p["stem_radius"] < p["mouth_radius"], "smaller than the mouth")
    _require(p, "wall", p["wall"] < 0.5 * p["stem_radius"], "less than half the stem radius")
    _require(p, "rim_height", p["rim_height"] < 0.5 * p["cone_height"], "below half the cone")


def _watering_can(p: dict) -> tuple[list, list]:
    R, H = p["radius"], p["height"]
    n = int(p["segments"])
    adds = [(_frustum(0.0, H, R, R, n), "body")]
    mf = _manifold()
    # spout: a tapering tube from low on the +x side, leaning out by spout_angle_deg
    a = math.radians(p["spout_angle_deg"])
    L = p["spout_length"]
    r = p["spout_radius"]
    spout = mf.Manifold.cylinder(L, r, 0.8 * r, 24)
    z0 = p["spout_base"]
    T_spout = _translation(R - 2.0 * p["spout_radius"], 0.0, z0) @ _rot_y(a)
    adds.append((_affine(spout, T_spout), "spout"))
    # handle: a loop over the top, its ends sunk into the lid
    handle = _loop_handle(p["handle_span"], p["handle_reach"], p["handle_thickness"], 36)
    # the loop lies in the xz plane bulging to +x; stand it up over the lid
    T_handle = _translation(-p["handle_offset"], 0.0, H - 0.005) @ _rot_y(-0.5 * math.pi)
    adds.append((_affine(handle, T_handle), "handle"))
    return adds, []


def _watering_can_check(p: dict) -> None:
    _require(p, "handle_span", p["handle_span"] + p["handle_thickness"] < 2.0 * p["radius"],
             "a handle that fits on the lid")
    _require(p, "spout_base", p["spout_base"] > 2.0 * p["spout_radius"],
             "a spout above the base")


def _plate(p: dict) -> tuple[list, list]:
    R, rb, t = p["radius"], p["base_radius"], p["thickness"]
    h, tr = p["rim_rise"], p["rim_thickness"]
    mf = _manifold()
    n = int(p["segments"])
    # profile in (r, z): a flat base out to rb, then a rim rising to height h at R
    top_in = (rb - 0.002, t)
    top_out = (R, h + tr)

    def z_top(r):
        return top_in[1] + (top_out[1] - top_in[1]) * (r - top_in[0]) / (top_out[0] - top_in[0])

    base = mf.CrossSection([np.array([
        (0.0, 0.0), (rb, 0.0), (rb, z_top(rb)), top_in, (0.0, t)])])
    rim = mf.CrossSection([np.array([
        (rb - _EPS, 0.0), (R, h), (R, h + tr), (rb - _EPS, z_top(rb - _EPS))])])
    return [
        (mf.Manifold.revolve(base, n), "body"),
        (mf.Manifold.revolve(rim, n), "rim"),
    ], []


def _plate_check(p: dict) -> None:
    _require(p, "base_radius", p["base_radius"] < p["radius"], "smaller than the radius")
    _require(p, "rim_rise", p["rim_rise"] > p["thickness"], "higher than the base thickness")


def _require(p: dict, name: str, ok: bool, what: str) -> None:
    if not ok:
        raise InputError(
            f"Shape parameters do not make a valid object: expected {name} giving {what}, "
            f"got {name}={p[name]!r}; change {name} or the sizes it depends on"
        )


@dataclass(frozen=True)
class _Kind:
    parts: tuple
    build: Callable
    check: Callable
    defaults: dict
    symmetry: str


_KINDS = {
    "mug": _Kind(
        parts=("body", "handle", "rim"), build=_mug, check=_mug_check, symmetry="none",
        defaults=dict(radius=0.036, height=0.11, wall=0.004, bottom=0.006, rim_height=0.01,
                      handle_span=0.06, handle_reach=0.03, handle_thickness=0.016,
                      handle_center=0.55, segments=64, density=2300.0)),
    "container": _Kind(
        parts=("body", "rim"), build=_container, check=_container_check, symmetry="z4",
        defaults=dict(width=0.07, depth=0.07, height=0.12, wall=0.004, bottom=0.005,
                      rim_height=0.01, corner_radius=0.012, segments=48, density=950.0)),
    "box": _Kind(
        parts=("body",), build=_box, check=_box_check, symmetry="none",
        defaults=dict(width=0.06, depth=0.15, height=0.11, corner_radius=0.002, segments=16,
                      density=400.0)),
    "pan": _Kind(
        parts=("body", "handle", "rim"), build=_pan, check=_pan_check, symmetry="none",
        defaults=dict(radius_bottom=0.08, radius_top=0.08, height=0.1, wall=0.004, bottom=0.005,
                      rim_height=0.01, handle_length=0.16, handle_width=0.024,
                      handle_thickness=0.014, handle_tilt_deg=8.0, handle_drop=0.004,
                      segments=64, density=2700.0)),
    "funnel": _Kind(
        parts=("body", "rim", "spout"), build=_funnel, check=_funnel_check, symmetry="z",
        defaults=dict(mouth_radius=0.06, stem_radius=0.0125, cone_height=0.07,
                      stem_length=0.05, wall=0.004, rim_height=0.008, segments=64,
                      density=950.0)),
    "watering-can": _Kind(
        parts=("body", "handle", "spout"), build=_watering_can, check=_watering_can_check,
        symmetry="none",
        defaults=dict(radius=0.065, height=0.16, spout_radius=0.009, spout_length=0.2,
                      spout_angle_deg=45.0, spout_base=0.04, handle_span=0.09,
                      handle_reach=0.05, handle_thickness=0.018, handle_offset=0.0,
                      segments=64, density=150.0)),
    "plate": _Kind(
        parts=("body", "rim"), build=_plate, check=_plate_check, symmetry="z",
        defaults=dict(radius=0.11, base_radius=0.08, thickness=0.006, rim_rise=0.017,
                      rim_thickness=0.005, segments=96, density=2300.0)),
}

# name -> (kind, parameters that differ from the kind's defaults)
_CATALOGUE = {
    "mug-tall": ("mug", dict(radius=0.036, height=0.115)),
    "container": ("container", {}),
    "pot": ("pan", {}),
    "mug-squat": ("mug", dict(radius=0.043, height=0.075, handle_span=0.042,
                              handle_reach=0.032, handle_center=0.5)),
    "box": ("box", {}),
    "funnel": ("funnel", {}),
    "frying-pan": ("pan", dict(radius_bottom=0.1, radius_top=0.12, height=0.045,
                               rim_height=0.008, handle_length=0.18, handle_width=0.026,
                               handle_thickness=0.012, handle_tilt_deg=12.0,
                               handle_drop=0.003)),
    "watering-can": ("watering-can", {}),
    "plate": ("plate", {}),
}


def list_objects() -> tuple:
    """Names of all catalogue objects, training objects first.

    Returns
    -------
    tuple of str
        ``TRAINING_OBJECTS + NOVEL_OBJECTS``.
    """
    return TRAINING_OBJECTS + NOVEL_OBJECTS


def object_parameters(name: str) -> dict:
    """Default shape parameters of a catalogue object (metres; ``*_deg`` in degrees).

    Parameters
    ----------
    name : str
        A name from :func:`list_objects`.

    Returns
    -------
    dict
        Every parameter :func:`make_object` accepts for this object, with its default.
    """
    kind, overrides = _lookup(name)
    return {**_KINDS[kind].defaults, **overrides}


def _lookup(name: str):
    try:
        return _CATALOGUE[name]
    except (KeyError, TypeError):
        raise InputError(
            f"Expected an object name from list_objects(), one of {list_objects()}, "
            f"got {name!r}"
        ) from None


def make_object(name: str, **shape_params) -> SimObject:
    """Build a catalogue object, optionally with changed shape parameters.

    Parameters
    ----------
    name : str
        A name from :func:`list_objects`, e.g. ``"mug-tall"``.
    **shape_params : float
        Parameters to change from the object's defaults (see
        :func:`object_parameters`): lengths in metres, angles in degrees where
        the name ends in ``_deg``, ``density`` in kg/m^3, ``segments`` the
        number of facets around circles.

    Returns
    -------
    SimObject
        Watertight, part-labelled mesh in the object frame (z up, origin at
        the centre of the bottom face), with mass and centre of mass.

    Raises
    ------
    InputError
        If the name is unknown, a parameter is unknown or not a positive
        finite number, or the parameters do not make a valid shape.
    """
    import trimesh

    kind_name, overrides = _lookup(name)
    kind = _KINDS[kind_name]
    params = {**kind.defaults, **overrides}
    unknown = sorted(set(shape_params) - set(params))
    if unknown:
        raise InputError(
            f"Expected shape parameters of {name!r} among {sorted(params)}, got unknown "
            f"{unknown}; see object_parameters({name!r})"
        )
    for key, value in shape_params.items():
        try:
            value = float(value)
        except (TypeError, ValueError):
            value = float("nan")
        if not math.isfinite(value) or (value <= 0.0 and key != "handle_offset"):
            raise InputError(
                f"Expected {key} of {name!r} to be a positive finite number, got "
                f"{shape_params[key]!r}"
            )
        params[key] = value
    params["segments"] = int(params["segments"])
    if params["segments"] < 8:
        raise InputError(f"Expected segments >= 8, got {params['segments']}")
    kind.check(params)
    adds, cuts = kind.build(params)
    vertices, faces, face_parts = _assemble(adds, cuts, kind.parts)
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    if not mesh.is_watertight or mesh.volume <= 0.0:
        raise InputError(
            f"Shape parameters {params} of {name!r} gave a mesh that is not a closed solid; "
            "use less extreme parameters"
        )
    density = float(params["density"])
    props = trimesh.triangles.mass_properties(mesh.triangles, density=density)
    T_obj_com = np.eye(4)
    T_obj_com[:3, 3] = props["center_mass"]
    face_parts.setflags(write=False)
    T_obj_com.setflags(write=False)
    inertia = np.asarray(props["inertia"], dtype=np.float64)
    inertia.setflags(write=False)
    return SimObject(
        name=name,
        kind=kind_name,
        mesh=mesh,
        face_parts=face_parts,
        part_names=kind.parts,
        density=density,
        mass=float(props["mass"]),
        T_obj_com=T_obj_com,
        inertia_com=inertia,
        symmetry=kind.symmetry,
        params=MappingProxyType(params),
    )


def _assemble(adds: list, cuts: list, part_names: tuple):
    """Union the adding pieces, subtract the cutting ones, and label each triangle.

    Returns
    -------
    vertices : ndarray, shape (V, 3)
    faces : ndarray of int64, shape (F, 3)
    face_parts : ndarray of int64, shape (F,)
    """
    mf = _manifold()
    part_of_id = {}

    def mark(pieces):
        marked = []
        for piece, part in pieces:
            piece = piece.as_original()
            part_of_id[piece.original_id()] = part_names.index(part)
            marked.append(piece)
        return marked

    solid = mf.Manifold.batch_boolean(mark(adds), mf.OpType.Add)
    if cuts:
        hollow = mf.Manifold.batch_boolean(mark(cuts), mf.OpType.Add)
        solid = solid - hollow
    out = solid.to_mesh64()
    vertices = np.ascontiguousarray(np.asarray(out.vert_properties)[:, :3], dtype=np.float64)
    faces = np.ascontiguousarray(np.asarray(out.tri_verts), dtype=np.int64)
    run_index = np.asarray(out.run_index, dtype=np.int64) // 3
    run_ids = np.asarray(out.run_original_id, dtype=np.int64)
    face_parts = np.empty(len(faces), dtype=np.int64)
    for k, original in enumerate(run_ids):
        face_parts[run_index[k]:run_index[k + 1]] = part_of_id[int(original)]
    return vertices, faces, face_parts


def part_mesh(obj: SimObject, part_name: str) -> trimesh.Trimesh:
    """The faces of one part as an (open) mesh in the object frame.

    Parameters
    ----------
    obj : SimObject
    part_name : str
        One of ``obj.part_names``.

    Returns
    -------
    trimesh.Trimesh
        The part's faces, metres, object frame; not watertight in general.
    """
    import trimesh

    index = obj.part_index(part_name)
    faces = obj.mesh.faces[obj.face_parts == index]
    mesh = trimesh.Trimesh(vertices=obj.mesh.vertices, faces=faces, process=False)
    mesh.remove_unreferenced_vertices()
    return mesh
