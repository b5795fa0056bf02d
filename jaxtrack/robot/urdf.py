"""Load a URDF once on the host and turn it into a ``Robot`` of numpy arrays.

Parsing uses pytorch-kinematics' bundled URDF parser (links, joints, collision and visual
geometry). Its complaints about attributes it ignores (``Unknown attribute "D" in ...
dynamics`` for a Panda) are captured and summarised in one warning; ``verbose=True`` puts
every message in it.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import warnings
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Mapping, Optional, Union

import numpy as np

from ..errors import URDFError  # noqa: F401  (a URDF jaxtrack cannot load; names the file, link or joint)
from .geometry import MAX_HULL_PLANES, PAD_OFFSET, build_sdf_grid, hull_data
from .kinematics import JOINT_FIXED, JOINT_PRISMATIC, JOINT_REVOLUTE, LinkGeometry, Robot

__all__ = ["URDFError", "URDFWarning", "load_robot", "builtin_robots", "builtin_path"]

_BUILTINS = {"robolink_rl_dp5": ("robolink_rl_dp5", "robolink_rl_dp5.urdf")}
MESH_MODES = ("auto", "hull", "grid")
#: A watertight mesh counts as convex when its volume is within this fraction of its hull's.
CONVEX_VOLUME_TOL = 1e-3


class URDFWarning(UserWarning):
    """Something in a URDF that jaxtrack worked around (see the message)."""


def builtin_robots() -> tuple[str, ...]:
    """Names of the robots shipped with jaxtrack."""
    return tuple(_BUILTINS)


def builtin_path(name: str) -> Path:
    """Path of a built-in robot's URDF inside the installed package."""
    folder, fname = _BUILTINS[name]
    return Path(str(resources.files("jaxtrack") / "data" / "robots" / folder / fname))


# --------------------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------------------


@contextlib.contextmanager
def _captured_parser_messages(sink: list):
    """Route urdf_parser_py's ``on_error`` (stderr by default) into ``sink``."""
    from pytorch_kinematics.urdf_parser_py import xml_reflection as xmlr
    from pytorch_kinematics.urdf_parser_py.xml_reflection import core

    saved = (core.on_error, xmlr.on_error)
    core.on_error = xmlr.on_error = sink.append
    try:
        yield
    finally:
        core.on_error, xmlr.on_error = saved


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _pose(origin) -> np.ndarray:
    t = np.eye(4)
    if origin is not None:
        if origin.rpy is not None:
            t[:3, :3] = _rpy_matrix(origin.rpy)
        if origin.xyz is not None:
            t[:3, 3] = np.asarray(origin.xyz, np.float64)
    return t


def _resolve(filename: str, urdf_path: Path, package_map: Mapping[str, str], where: str) -> Path:
    """Resolve a mesh URI against the URDF file (relative paths, file://, package://)."""
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
        pkg, _, sub = rest.partition("/")
        if pkg in package_map:
            return Path(package_map[pkg]) / sub
        # Common layout: the URDF lives somewhere inside the package directory.
        for anc in [urdf_path.parent, *urdf_path.parent.parents]:
            if anc.name == pkg and (anc / sub).exists():
                return anc / sub
            if (anc / pkg / sub).exists():
                return anc / pkg / sub
        raise URDFError(f"{urdf_path}: {where} mesh {filename!r}: package {pkg!r} not found; "
                        f"pass package_map={{{pkg!r}: '/path/to/{pkg}'}}")
    if filename.startswith("file://"):
        filename = filename[len("file://"):]
    p = Path(filename)
    return p if p.is_absolute() else urdf_path.parent / p


@dataclass
class _Solid:
    kind: str  # sphere, capsule, cylinder, box, mesh
    link: int
    pose: np.ndarray  # (4,4) solid frame -> link frame
    params: tuple = ()
    mesh_path: Optional[Path] = None
    mesh_scale: tuple = (1.0, 1.0, 1.0)
    where: str = ""


@dataclass
class _Parsed:
    name: str
    links: list
    parent: list
    joints: list  # per link: urdf joint or None
    solids: list = field(default_factory=list)


def _parse(path: Path, text: str, package_map: Mapping[str, str], verbose: bool) -> _Parsed:
    urdf = _read_urdf(path, text, verbose)
    link_map = {l.name: l for l in urdf.links}
    if not link_map:
        raise URDFError(f"{path}: the URDF has no links")
    links, parent, joints = _kinematic_tree(path, urdf, link_map)
    out = _Parsed(urdf.name or path.stem, links, parent, joints)
    for li, name in enumerate(links):
        out.solids.extend(_link_solids(path, li, name, link_map[name], package_map))
    return out


def _read_urdf(path: Path, text: str, verbose: bool):
    """The urdf_parser_py model of ``text``; what the parser ignored becomes one URDFWarning."""
    from pytorch_kinematics.urdf_parser_py.urdf import URDF

    messages: list[str] = []
    try:
        with _captured_parser_messages(messages):
            urdf = URDF.from_xml_string(text.encode("utf-8") if isinstance(text, str) else text)
    except Exception as e:  # lxml XMLSyntaxError, urdf_parser_py ParseError, AssertionError
        raise URDFError(f"{path}: malformed URDF ({type(e).__name__}: {e})") from e
    if messages:
        shown = messages if verbose else messages[:3]
        more = "" if verbose or len(messages) <= 3 else (
            f"\n  ... and {len(messages) - 3} more; load_robot(..., verbose=True) lists them all")
        warnings.warn(
            f"{path}: the URDF parser ignored {len(messages)} unsupported attribute(s)/tag(s) "
            "(harmless for kinematics and collision geometry):\n  " + "\n  ".join(shown) + more,
            URDFWarning, stacklevel=5)
    return urdf


def _kinematic_tree(path: Path, urdf, link_map: dict):
    """Checked joints, then the links depth first from the single root: (links, parent
    index per link, joint per link (None at the root))."""
    children: dict[str, list] = {}
    has_parent = {}
    for j in urdf.joints:
        for end in (j.parent, j.child):
            if end not in link_map:
                raise URDFError(f"{path}: joint {j.name!r} refers to unknown link {end!r}")
        if j.type in ("floating", "planar"):
            raise URDFError(f"{path}: joint {j.name!r} has type {j.type!r}, which jaxtrack does not support "
                            "(supported: revolute, continuous, prismatic, fixed)")
        if j.type not in ("revolute", "continuous", "prismatic", "fixed"):
            raise URDFError(f"{path}: joint {j.name!r} has unknown type {j.type!r}")
        if j.child in has_parent:
            raise URDFError(f"{path}: link {j.child!r} is the child of two joints "
                            f"({has_parent[j.child]!r} and {j.name!r})")
        has_parent[j.child] = j.name
        children.setdefault(j.parent, []).append(j)
    roots = [l.name for l in urdf.links if l.name not in has_parent]
    if len(roots) != 1:
        raise URDFError(f"{path}: expected exactly one root link, found {roots or 'none (a cycle)'}")

    links, parent, joints = [], [], []

    def visit(name, p, joint):
        links.append(name)
        parent.append(p)
        joints.append(joint)
        me = len(links) - 1
        for j in children.get(name, []):
            visit(j.child, me, j)

    visit(roots[0], -1, None)
    if len(links) != len(link_map):
        missing = sorted(set(link_map) - set(links))
        raise URDFError(f"{path}: links {missing} are not connected to the root {roots[0]!r}")
    return links, parent, joints


def _link_solids(path: Path, li: int, name: str, link, package_map: Mapping[str, str]) -> list:
    """The solids of link ``li``: its collision geometry, else (with a warning) its visual one."""
    elems, what = link.collisions, "collision"
    if not elems and link.visuals:
        warnings.warn(f"{path}: link {name!r} has no collision geometry; using its visual geometry",
                      URDFWarning, stacklevel=5)
        elems, what = link.visuals, "visual"
    return [_solid(path, li, e, f"link {name!r} {what} #{k}", package_map) for k, e in enumerate(elems)]


def _solid(path: Path, li: int, e, where: str, package_map: Mapping[str, str]) -> _Solid:
    """One URDF collision/visual element of link ``li`` as a ``_Solid``."""
    from pytorch_kinematics.urdf_parser_py.urdf import Box, Capsule, Cylinder, Mesh, Sphere

    g = e.geometry
    pose = _pose(e.origin)
    if isinstance(g, Sphere):
        return _Solid("sphere", li, pose, (float(g.radius),), where=where)
    if isinstance(g, Box):
        return _Solid("box", li, pose, tuple(float(v) for v in g.size), where=where)
    if isinstance(g, Capsule):
        return _Solid("capsule", li, pose, (float(g.radius), float(g.length)), where=where)
    if isinstance(g, Cylinder):
        return _Solid("cylinder", li, pose, (float(g.radius), float(g.length)), where=where)
    if isinstance(g, Mesh):
        mpath = _resolve(g.filename, path, package_map, where)
        if not mpath.is_file():
            raise URDFError(f"{path}: {where} mesh {g.filename!r} not found (looked for {mpath})")
        scale = tuple(float(v) for v in (g.scale if g.scale is not None else (1.0, 1.0, 1.0)))
        if len(scale) == 1:
            scale = scale * 3
        return _Solid("mesh", li, pose, (), mpath, scale, where=where)
    if g is None:
        raise URDFError(f"{path}: {where} has no geometry")
    raise URDFError(f"{path}: {where} has unsupported geometry {type(g).__name__}")


# --------------------------------------------------------------------------------------
# Building the Robot
# --------------------------------------------------------------------------------------


def _load_mesh(solid: _Solid, urdf_path: Path):
    import logging

    import trimesh

    log = logging.getLogger("trimesh")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        mesh = trimesh.load(str(solid.mesh_path), force="mesh")
    except Exception as e:
        raise URDFError(f"{urdf_path}: {solid.where} mesh {solid.mesh_path} could not be read: {e}") from e
    finally:
        log.setLevel(level)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise URDFError(f"{urdf_path}: {solid.where} mesh {solid.mesh_path} contains no triangles")
    v = np.asarray(mesh.vertices, np.float64) * np.asarray(solid.mesh_scale)
    v = v @ solid.pose[:3, :3].T + solid.pose[:3, 3]
    return trimesh.Trimesh(v, np.asarray(mesh.faces), process=True)


def _mesh_key(solid: _Solid) -> str:
    h = hashlib.sha256(solid.mesh_path.read_bytes())
    h.update(np.asarray(solid.mesh_scale, np.float64).tobytes())
    h.update(np.round(solid.pose, 12).tobytes())
    return h.hexdigest()


def _build(parsed: _Parsed, path: Path, source: str, mesh_mode: str, grid_cell: float,
           grid_pad: float) -> Robot:
    L = len(parsed.links)
    origin = np.tile(np.eye(4), (L, 1, 1))
    axis = np.tile(np.array([1.0, 0.0, 0.0]), (L, 1))
    mult = np.ones(L)
    off = np.zeros(L)
    jtype, qidx, ljoint = [], [], []
    actuated, lower, upper = [], [], []
    mimics = {}
    for li, j in enumerate(parsed.joints):
        if j is None:
            jtype.append(JOINT_FIXED)
            qidx.append(-1)
            ljoint.append("")
            continue
        ljoint.append(j.name)
        origin[li] = _pose(j.origin)
        if j.type == "fixed":
            jtype.append(JOINT_FIXED)
            qidx.append(-1)
            continue
        ax = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), np.float64)
        n = np.linalg.norm(ax)
        if not n > 0:
            raise URDFError(f"{path}: joint {j.name!r} has a zero axis")
        axis[li] = ax / n
        jtype.append(JOINT_PRISMATIC if j.type == "prismatic" else JOINT_REVOLUTE)
        if j.mimic is not None:
            mimics[li] = j
            qidx.append(-1)
            continue
        qidx.append(len(actuated))
        actuated.append(j.name)
        if j.type == "continuous" or j.limit is None:
            lower.append(-np.inf)
            upper.append(np.inf)
        else:
            lower.append(float(j.limit.lower))
            upper.append(float(j.limit.upper))
    for li, j in mimics.items():
        if j.mimic.joint not in actuated:
            raise URDFError(f"{path}: joint {j.name!r} mimics {j.mimic.joint!r}, which is not an actuated joint")
        qidx[li] = actuated.index(j.mimic.joint)
        mult[li] = 1.0 if j.mimic.multiplier is None else float(j.mimic.multiplier)
        off[li] = 0.0 if j.mimic.offset is None else float(j.mimic.offset)

    geometry = _build_geometry(parsed.solids, path, mesh_mode, grid_cell, grid_pad)
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    return Robot(
        origin=f32(origin), axis=f32(axis), multiplier=f32(mult), offset=f32(off),
        lower=f32(lower), upper=f32(upper), geometry=geometry,
        name=parsed.name, source=source, link_names=tuple(parsed.links), joint_names=tuple(actuated),
        base_link=parsed.links[0], parent=tuple(parsed.parent), link_joint=tuple(ljoint),
        joint_type=tuple(jtype), q_index=tuple(qidx),
    )


def _build_geometry(solids, path: Path, mesh_mode: str, grid_cell: float, grid_pad: float) -> LinkGeometry:
    sph, cap, cyl, box, hulls, grids = [], [], [], [], [], []
    for s in solids:
        R, t = s.pose[:3, :3], s.pose[:3, 3]
        if s.kind == "sphere":
            sph.append((s.link, t, s.params[0]))
        elif s.kind in ("capsule", "cylinder"):
            r, length = s.params
            a, b = t - R[:, 2] * length / 2, t + R[:, 2] * length / 2
            (cap if s.kind == "capsule" else cyl).append((s.link, a, b, r))
        elif s.kind == "box":
            box.append((s.link, t, R, np.asarray(s.params) / 2))
        else:
            mesh = _load_mesh(s, path)
            mode = mesh_mode
            if mode == "auto":
                convex = mesh.is_watertight and (
                    abs(mesh.convex_hull.volume - mesh.volume) <= CONVEX_VOLUME_TOL * mesh.convex_hull.volume)
                mode = "hull"
                if not convex:
                    if mesh.is_watertight:
                        mode = "grid"
                    else:
                        warnings.warn(f"{path}: {s.where} mesh {s.mesh_path.name} is not watertight; "
                                      "using its convex hull", URDFWarning, stacklevel=4)
            if mode == "hull":
                hd = hull_data(mesh.vertices)
                if len(hd.normal) > MAX_HULL_PLANES and mesh_mode == "auto" and mesh.is_watertight:
                    mode = "grid"
                else:
                    hulls.append((s.link, hd))
            if mode == "grid":
                if not mesh.is_watertight:
                    raise URDFError(f"{path}: {s.where} mesh {s.mesh_path} is not watertight; an SDF grid "
                                    "needs a closed mesh (use mesh_mode='hull')")
                gd = build_sdf_grid(mesh.vertices, mesh.faces, grid_cell, grid_pad, key=_mesh_key(s))
                grids.append((s.link, gd, hull_data(mesh.vertices), s.mesh_path.name))

    def arr(rows, shape):
        return np.asarray(rows, np.float32).reshape((len(rows),) + shape)

    nf = max([len(h.normal) for _, h in hulls] + [1])
    hn = np.zeros((len(hulls), nf, 3), np.float32)
    ho = np.full((len(hulls), nf), PAD_OFFSET, np.float32)
    for k, (_, h) in enumerate(hulls):
        hn[k, : len(h.normal)] = h.normal
        ho[k, : len(h.offset)] = h.offset
    gf = max([len(g[2].normal) for g in grids] + [1])
    gn = np.zeros((len(grids), gf, 3), np.float32)
    go = np.full((len(grids), gf), PAD_OFFSET, np.float32)
    for k, g in enumerate(grids):
        gn[k, : len(g[2].normal)] = g[2].normal
        go[k, : len(g[2].offset)] = g[2].offset
    return LinkGeometry(
        sphere_center=arr([s[1] for s in sph], (3,)), sphere_radius=arr([s[2] for s in sph], ()),
        capsule_a=arr([c[1] for c in cap], (3,)), capsule_b=arr([c[2] for c in cap], (3,)),
        capsule_radius=arr([c[3] for c in cap], ()),
        cylinder_a=arr([c[1] for c in cyl], (3,)), cylinder_b=arr([c[2] for c in cyl], (3,)),
        cylinder_radius=arr([c[3] for c in cyl], ()),
        box_center=arr([b[1] for b in box], (3,)), box_rotation=arr([b[2] for b in box], (3, 3)),
        box_half=arr([b[3] for b in box], (3,)),
        hull_normal=hn, hull_offset=ho,
        hull_edge_c=tuple(h.edge_c for _, h in hulls), hull_edge_k=tuple(h.edge_k for _, h in hulls),
        hull_cone_ginv=tuple(h.cone_ginv for _, h in hulls),
        hull_center=arr([h.center for _, h in hulls], (3,)), hull_radius=arr([h.radius for _, h in hulls], ()),
        grid_values=tuple(g[1].values for g in grids), grid_origin=arr([g[1].origin for g in grids], (3,)),
        grid_cell=arr([g[1].cell for g in grids], ()),
        grid_bounds_min=arr([g[1].bounds_min for g in grids], (3,)),
        grid_bounds_max=arr([g[1].bounds_max for g in grids], (3,)),
        grid_hull_normal=gn, grid_hull_offset=go,
        sphere_link=tuple(s[0] for s in sph), capsule_link=tuple(c[0] for c in cap),
        cylinder_link=tuple(c[0] for c in cyl), box_link=tuple(b[0] for b in box),
        hull_link=tuple(l for l, _ in hulls), hull_nfaces=tuple(len(h.normal) for _, h in hulls),
        hull_edges=tuple(h.edges for _, h in hulls), hull_cones=tuple(h.cones for _, h in hulls),
        grid_link=tuple(g[0] for g in grids), grid_names=tuple(g[3] for g in grids),
    )


def load_robot(source: Union[str, os.PathLike], package_map: Optional[Mapping[str, str]] = None,
               verbose: bool = False, mesh_mode: str = "auto", grid_cell: float = 0.005,
               grid_pad: float = 0.03) -> Robot:
    """Load a robot from a URDF path or a built-in name (``builtin_robots()``).

    Args:
      source: URDF file path, or ``"robolink_rl_dp5"``.
      package_map: ``{package: directory}`` for ``package://`` mesh URIs (otherwise the
        package is searched among the URDF's parent directories).
      verbose: list every message of the URDF parser instead of a summary.
      mesh_mode: ``"auto"`` (convex watertight meshes -> exact convex polytope; non-convex
        closed meshes -> SDF grid; open meshes -> convex hull with a warning), ``"hull"``
        (always the convex hull: fastest, encloses the mesh) or ``"grid"``.
      grid_cell, grid_pad: SDF grid spacing and padding around the mesh (m). Grids are
        cached under ``$JAXTRACK_CACHE`` (default ``~/.cache/jaxtrack``) by mesh file hash.

    Raises:
      URDFError naming the file and the offending link/joint (unsupported joint types,
      missing mesh files, malformed XML, broken trees).
    """
    if mesh_mode not in MESH_MODES:
        raise ValueError(f"load_robot: mesh_mode must be one of {MESH_MODES}, got {mesh_mode!r}")
    src = str(source)
    if src in _BUILTINS:
        path = builtin_path(src)
        label = src
    else:
        path = Path(src).expanduser()
        label = str(path)
        if not path.is_file():
            raise FileNotFoundError(f"load_robot: {path} is not a file and not a built-in robot "
                                    f"(built-ins: {list(_BUILTINS)})")
    try:
        text = path.read_text()
    except UnicodeDecodeError as e:
        raise URDFError(f"{path}: not a URDF text file (byte {e.start} is not UTF-8 text); give a .urdf file") from None
    parsed = _parse(path, text, dict(package_map or {}), verbose)
    return _build(parsed, path, label, mesh_mode, grid_cell, grid_pad)
