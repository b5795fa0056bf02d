"""The robot as the cameras see it, when that differs from the model the tracker filters with.

A real rig's depth cameras see the robot's true surface (closest to its *visual* meshes);
the tracker removes points with the URDF's *collision* model. A scenario's
``render_robot: {urdf: [CANDIDATE, ...], geometry: visual}`` draws the first candidate URDF
that exists from its ``<visual>`` (or ``<collision>``) elements while the tracker's robot
(``robot:``) stays the filter model. Both are posed with the same joint values (matched by
joint name), so the two models must share their kinematics.

Candidates: ``shared:REL`` (under ``$JAXTRACK_SHARED``, default ``<repo>/../shared``),
``builtin:NAME`` (``jaxtrack/data/robots/<robot>/NAME.urdf``; e.g.
``builtin:robolink_rl_dp5_visual``, a primitive visual model of the built-in robot with
rounded links inside its collision boxes), or a path (relative to the scenario file).

The renderer draws convex solids, so every mesh is split into its connected parts and each
part is drawn as its 26-DOP: the intersection of the 26 supporting half-spaces of the part
along the link frame's axes, face diagonals and corner diagonals (encloses the part, <= 26
faces; a cylinder's cross-section becomes an octagon). Primitives (box, cylinder, sphere,
capsule) are drawn exactly.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
from pathlib import Path

import numpy as np

from .schema import ScenarioError

__all__ = ["resolve_candidate", "load_render_robot", "kdop_vertices", "KDOP_DIRECTIONS"]


def _directions() -> np.ndarray:
    d = [v for v in itertools.product((-1, 0, 1), repeat=3) if any(v)]
    d = np.asarray(d, np.float64)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


#: (26,3) unit directions of the 26-DOP.
KDOP_DIRECTIONS = _directions()
#: Offsets are pushed out by this much (m) so a flat part (a 1 cm disc) stays a solid.
KDOP_PAD = 1e-4


def _shared_dir() -> Path:
    return Path(os.environ.get("JAXTRACK_SHARED", Path(__file__).resolve().parents[3] / "shared"))


def resolve_candidate(cand: str, base_dir: Path | None) -> Path:
    """Path of one ``render_robot.urdf`` candidate (it may not exist)."""
    if cand.startswith("shared:"):
        return _shared_dir() / cand[len("shared:"):]
    if cand.startswith("builtin:"):
        from importlib import resources

        name = cand[len("builtin:"):]
        root = Path(str(resources.files("jaxtrack") / "data" / "robots"))
        hits = sorted(root.glob(f"*/{name}.urdf"))
        return hits[0] if hits else root / f"{name}.urdf"
    p = Path(cand).expanduser()
    return p if p.is_absolute() or base_dir is None else base_dir / p


def kdop_vertices(points: np.ndarray) -> np.ndarray:
    """Vertices of the 26-DOP of ``points`` (P,3) (see the module docstring)."""
    from scipy.spatial import HalfspaceIntersection

    pts = np.asarray(points, np.float64)
    off = np.max(pts @ KDOP_DIRECTIONS.T, axis=0) + KDOP_PAD
    inner = pts.mean(axis=0)
    return HalfspaceIntersection(np.c_[KDOP_DIRECTIONS, -off], inner).intersections


def _element_solids(elem, link: int, urdf_path: Path):
    """(kind, link, params) rows of one URDF visual/collision element, meshes as k-DOP parts."""
    from pytorch_kinematics.urdf_parser_py.urdf import Box, Capsule, Cylinder, Mesh, Sphere

    from ..robot.urdf import _pose, _resolve

    g, pose = elem.geometry, _pose(elem.origin)
    R, t = pose[:3, :3], pose[:3, 3]
    if isinstance(g, Sphere):
        return [("sphere", link, (t, float(g.radius)))]
    if isinstance(g, Box):
        return [("box", link, (t, R, 0.5 * np.asarray(g.size, np.float64)))]
    if isinstance(g, (Capsule, Cylinder)):
        r, length = float(g.radius), float(g.length)
        kind = "capsule" if isinstance(g, Capsule) else "cylinder"
        return [(kind, link, (t - R[:, 2] * length / 2, t + R[:, 2] * length / 2, r))]
    if isinstance(g, Mesh):
        import logging

        import trimesh

        path = _resolve(g.filename, urdf_path, {}, "render_robot")
        log = logging.getLogger("trimesh")
        level = log.level
        log.setLevel(logging.ERROR)
        try:
            mesh = trimesh.load(str(path), force="mesh")
        finally:
            log.setLevel(level)
        scale = np.asarray(g.scale if g.scale is not None else (1.0, 1.0, 1.0), np.float64)
        rows = []
        for part in mesh.split(only_watertight=False):
            v = (np.asarray(part.vertices, np.float64) * scale) @ R.T + t
            if len(v) >= 4 and np.linalg.matrix_rank(v - v.mean(0), tol=1e-6) == 3:
                rows.append(("hull", link, kdop_vertices(v)))
        return rows
    return []


def _geometry(rows, template):
    """A LinkGeometry holding ``rows`` (the template supplies dtypes and empty grids)."""
    from ..robot.geometry import PAD_OFFSET, hull_data

    def arr(kind, i, shape):
        vals = [r[2][i] for r in rows if r[0] == kind]
        return np.asarray(vals, np.float32).reshape((len(vals),) + shape)

    def links(kind):
        return tuple(r[1] for r in rows if r[0] == kind)

    hulls = [(r[1], hull_data(r[2])) for r in rows if r[0] == "hull"]
    nf = max([len(h.normal) for _, h in hulls] + [1])
    hn = np.zeros((len(hulls), nf, 3), np.float32)
    ho = np.full((len(hulls), nf), PAD_OFFSET, np.float32)
    for k, (_, h) in enumerate(hulls):
        hn[k, :len(h.normal)], ho[k, :len(h.offset)] = h.normal, h.offset
    empty = {f.name: getattr(template, f.name) for f in dataclasses.fields(template) if f.name.startswith("grid")}
    return dataclasses.replace(
        template, **empty,
        sphere_center=arr("sphere", 0, (3,)), sphere_radius=arr("sphere", 1, ()),
        capsule_a=arr("capsule", 0, (3,)), capsule_b=arr("capsule", 1, (3,)), capsule_radius=arr("capsule", 2, ()),
        cylinder_a=arr("cylinder", 0, (3,)), cylinder_b=arr("cylinder", 1, (3,)),
        cylinder_radius=arr("cylinder", 2, ()),
        box_center=arr("box", 0, (3,)), box_rotation=arr("box", 1, (3, 3)), box_half=arr("box", 2, (3,)),
        hull_normal=hn, hull_offset=ho, hull_edge_c=tuple(h.edge_c for _, h in hulls),
        hull_edge_k=tuple(h.edge_k for _, h in hulls), hull_cone_ginv=tuple(h.cone_ginv for _, h in hulls),
        hull_center=np.asarray([h.center for _, h in hulls], np.float32).reshape(-1, 3),
        hull_radius=np.asarray([h.radius for _, h in hulls], np.float32).reshape(-1),
        sphere_link=links("sphere"), capsule_link=links("capsule"), cylinder_link=links("cylinder"),
        box_link=links("box"), hull_link=tuple(lk for lk, _ in hulls),
        hull_nfaces=tuple(len(h.normal) for _, h in hulls), hull_edges=tuple(h.edges for _, h in hulls),
        hull_cones=tuple(h.cones for _, h in hulls),
    )


def _no_grids(geom):
    """The geometry with its SDF grids dropped (a drawn model never needs them)."""
    z3 = np.zeros((0, 3), np.float32)
    return dataclasses.replace(geom, grid_values=(), grid_origin=z3, grid_cell=np.zeros((0,), np.float32),
                               grid_bounds_min=z3, grid_bounds_max=z3,
                               grid_hull_normal=np.zeros((0, 1, 3), np.float32),
                               grid_hull_offset=np.zeros((0, 1), np.float32), grid_link=(), grid_names=())


def load_render_robot(spec: dict, robot, base_dir: Path | None = None):
    """``(drawn Robot, info dict)`` for a scenario's ``render_robot`` spec; ``robot`` is the
    tracker's model (its joint names must all exist in the drawn one). ``info``: ``source``
    (the URDF used), ``geometry`` (visual/collision), ``kind``, solid counts, and the
    candidates that were absent."""
    import warnings

    from pytorch_kinematics.urdf_parser_py.urdf import URDF

    from ..robot.urdf import URDFWarning, load_robot

    where = spec.get("where", "render_robot: ")
    tried = []
    for cand in spec["urdf"]:
        path = resolve_candidate(cand, base_dir)
        if path.is_file():
            break
        tried.append(str(path))
    else:
        raise ScenarioError(f"{where}none of the URDF candidates exists: {tried}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", URDFWarning)
        drawn = load_robot(str(path), mesh_mode="hull")
        urdf = URDF.from_xml_string(path.read_bytes())
    missing = [j for j in robot.joint_names if j not in drawn.joint_names]
    if missing:
        raise ScenarioError(f"{where}{path} has no joint(s) {missing}; the drawn robot must share the tracker "
                            f"robot's joints {list(robot.joint_names)}")
    rows = []
    for link in urdf.links:
        li = drawn.link_names.index(link.name)
        elems = link.visuals if spec["geometry"] == "visual" else link.collisions
        for e in elems:
            rows += _element_solids(e, li, path)
    drawn = dataclasses.replace(drawn, geometry=_geometry(rows, _no_grids(drawn.geometry)))
    meshes = any(r[0] == "hull" for r in rows)
    kind = (f"{spec['geometry']} meshes of {path.name} (26-DOP of each connected mesh part)" if meshes
            else f"{spec['geometry']} primitives of {path.name}")
    counts = {k: sum(r[0] == k for r in rows) for k in ("sphere", "capsule", "cylinder", "box", "hull")}
    return drawn, {"source": str(path), "geometry": spec["geometry"], "kind": kind, "solids": counts,
                   "absent_candidates": tried}
