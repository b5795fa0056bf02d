"""The robot model as a pytree and its forward kinematics.

``Robot`` keeps the topology (names, parent indices, joint types, which geometry each link
has) as static meta fields (tuples, hashable) and every number (joint origins, axes,
limits, geometry) as array leaves, so ``jax.jit(forward_kinematics)(robot, q)`` compiles
the kinematic tree into straight-line code and ``vmap`` over ``q`` works.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Mapping, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = [
    "JOINT_FIXED",
    "JOINT_REVOLUTE",
    "JOINT_PRISMATIC",
    "LinkGeometry",
    "Robot",
    "forward_kinematics",
    "joint_vector",
]

JOINT_FIXED = 0
JOINT_REVOLUTE = 1
JOINT_PRISMATIC = 2


def _register(meta: tuple[str, ...]):
    def wrap(cls):
        names = [f.name for f in dataclasses.fields(cls)]
        return jax.tree_util.register_dataclass(
            cls, data_fields=[n for n in names if n not in meta], meta_fields=list(meta))

    return wrap


_GEOM_META = (
    "sphere_link", "capsule_link", "cylinder_link", "box_link", "hull_link", "hull_nfaces",
    "hull_edges", "hull_cones", "grid_link", "grid_names",
)


@_register(_GEOM_META)
@dataclass
class LinkGeometry:
    """Collision geometry in the link frames (arrays are leaves, link indices static).

    Attributes:
      sphere_center (S,3), sphere_radius (S,); capsule_a, capsule_b (Cp,3),
      capsule_radius (Cp,); cylinder_a, cylinder_b (Cy,3) cap centres, cylinder_radius (Cy,);
      box_center (B,3), box_rotation (B,3,3) columns = box axes, box_half (B,3);
      hull_normal (H,F,3), hull_offset (H,F) padded (normal 0, offset 1e9), hull_edge_c /
      hull_edge_k / hull_cone_ginv: tuples (one array per hull) of the exterior features
      (see ``geometry.hull_terms``); hull_center (H,3), hull_radius (H,) bounding spheres;
      grid_values: tuple of (nx,ny,nz) SDF grids, grid_origin (G,3), grid_cell (G,),
      grid_bounds_min/max (G,3) mesh bounds, grid_hull_normal (G,F,3) / grid_hull_offset
      (G,F) the mesh's convex hull (what ``robot_shapes`` shows for a grid mesh).
      ``*_link``: static tuples of owning link indices.
    """

    sphere_center: Array
    sphere_radius: Array
    capsule_a: Array
    capsule_b: Array
    capsule_radius: Array
    cylinder_a: Array
    cylinder_b: Array
    cylinder_radius: Array
    box_center: Array
    box_rotation: Array
    box_half: Array
    hull_normal: Array
    hull_offset: Array
    hull_edge_c: tuple
    hull_edge_k: tuple
    hull_cone_ginv: tuple
    hull_center: Array
    hull_radius: Array
    grid_values: tuple
    grid_origin: Array
    grid_cell: Array
    grid_bounds_min: Array
    grid_bounds_max: Array
    grid_hull_normal: Array
    grid_hull_offset: Array
    sphere_link: tuple = ()
    capsule_link: tuple = ()
    cylinder_link: tuple = ()
    box_link: tuple = ()
    hull_link: tuple = ()
    hull_nfaces: tuple = ()
    hull_edges: tuple = ()
    hull_cones: tuple = ()
    grid_link: tuple = ()
    grid_names: tuple = ()

    @property
    def num_solids(self) -> int:
        return (len(self.sphere_link) + len(self.capsule_link) + len(self.cylinder_link)
                + len(self.box_link) + len(self.hull_link) + len(self.grid_link))

    @property
    def needs_culling(self) -> bool:
        """True when some solid is expensive per point (exact hull features or grids)."""
        return bool(self.grid_link) or any(len(e) or len(c) for e, c in zip(self.hull_edges, self.hull_cones))


_ROBOT_META = (
    "name", "source", "link_names", "joint_names", "base_link", "parent", "link_joint",
    "joint_type", "q_index",
)


@_register(_ROBOT_META)
@dataclass
class Robot:
    """A robot model: static topology + array leaves (see module docstring).

    Attributes:
      name: robot name; source: where it was loaded from (path or built-in name).
      link_names: (L,) link names in topological order (parents first); base_link = [0].
      joint_names: (J,) actuated joints in q order (depth-first from the base, as
        pytorch-kinematics orders them).
      parent: (L,) parent link index (-1 for the base).
      link_joint: (L,) name of the joint that moves each link ("" for the base).
      joint_type: (L,) JOINT_FIXED / JOINT_REVOLUTE / JOINT_PRISMATIC of that joint.
      q_index: (L,) index into q driving that joint (-1 if fixed).
      origin: (L,4,4) joint origin: parent link frame -> joint frame at q = 0.
      axis: (L,3) unit joint axis in the joint frame.
      multiplier, offset: (L,) joint value = multiplier * q[q_index] + offset (mimic
        joints; 1 and 0 otherwise).
      lower, upper: (J,) position limits (-inf/inf for continuous joints).
      geometry: LinkGeometry in link frames.
    """

    origin: Float[Array, "L 4 4"]
    axis: Float[Array, "L 3"]
    multiplier: Float[Array, "L"]
    offset: Float[Array, "L"]
    lower: Float[Array, "J"]
    upper: Float[Array, "J"]
    geometry: LinkGeometry
    name: str = "robot"
    source: str = ""
    link_names: tuple = ()
    joint_names: tuple = ()
    base_link: str = ""
    parent: tuple = ()
    link_joint: tuple = ()
    joint_type: tuple = ()
    q_index: tuple = ()

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def num_links(self) -> int:
        return len(self.link_names)

    def link_index(self, name: str) -> int:
        try:
            return self.link_names.index(name)
        except ValueError:
            raise KeyError(f"robot {self.name!r} has no link {name!r}; links: {list(self.link_names)}") from None

    def __repr__(self) -> str:
        g = self.geometry
        return (f"Robot({self.name!r}, links={self.num_links}, joints={list(self.joint_names)}, "
                f"solids={g.num_solids} [spheres {len(g.sphere_link)}, capsules {len(g.capsule_link)}, "
                f"cylinders {len(g.cylinder_link)}, boxes {len(g.box_link)}, hulls {len(g.hull_link)}, "
                f"grids {len(g.grid_link)}], source={self.source!r})")


def _axis_angle(axis, angle):
    """Rotation matrix (3,3) about unit axis (3,) by angle () (Rodrigues)."""
    x, y, z = axis[0], axis[1], axis[2]
    c, s = jnp.cos(angle), jnp.sin(angle)
    t = 1.0 - c
    return jnp.stack([
        jnp.stack([c + x * x * t, x * y * t - z * s, x * z * t + y * s]),
        jnp.stack([y * x * t + z * s, c + y * y * t, y * z * t - x * s]),
        jnp.stack([z * x * t - y * s, z * y * t + x * s, c + z * z * t]),
    ])


def forward_kinematics(robot: Robot, q: Float[Array, "J"]) -> Float[Array, "L 4 4"]:
    """Link-to-base transforms (L,4,4) for joint positions q (J,) in ``robot.joint_names``
    order. Jittable; ``vmap`` over q for batches."""
    with jax.named_scope("forward_kinematics"):
        q = jnp.asarray(q)
        dtype = jnp.result_type(q.dtype, jnp.float32)
        q = q.astype(dtype)
        origin = jnp.asarray(robot.origin, dtype)
        if q.shape != (robot.num_joints,):
            raise ValueError(f"forward_kinematics: q must have shape ({robot.num_joints},) for joints "
                             f"{list(robot.joint_names)}, got {q.shape}")
        out = []
        for link in range(robot.num_links):
            p = robot.parent[link]
            if p < 0:
                out.append(jnp.eye(4, dtype=dtype))
                continue
            local = origin[link]
            kind = robot.joint_type[link]
            if kind != JOINT_FIXED:
                v = robot.multiplier[link] * q[robot.q_index[link]] + robot.offset[link]
                ax = jnp.asarray(robot.axis[link], dtype)
                if kind == JOINT_REVOLUTE:
                    rot = local[:3, :3] @ _axis_angle(ax, v)
                    local = local.at[:3, :3].set(rot)
                else:
                    local = local.at[:3, 3].add(local[:3, :3] @ (ax * v))
            out.append(out[p] @ local)
        return jnp.stack(out)


def joint_vector(robot: Robot, positions, values: Optional[Sequence[float]] = None) -> np.ndarray:
    """Joint positions (J,) float32 in the robot's q order, from a ``{name: value}``
    mapping or from ``(names, values)`` (e.g. a JointState message). Extra names are
    ignored; missing ones raise a KeyError that lists them."""
    if values is not None:
        names = list(positions)
        vals = list(np.asarray(values, np.float64).reshape(-1))
        if len(names) != len(vals):
            raise ValueError(f"joint_vector: {len(names)} names but {len(vals)} values")
        mapping = dict(zip(names, vals))
    elif isinstance(positions, Mapping):
        mapping = dict(positions)
    elif isinstance(positions, tuple) and len(positions) == 2:
        return joint_vector(robot, positions[0], positions[1])
    else:
        raise TypeError("joint_vector: pass a {name: value} mapping or (names, values)")
    missing = [n for n in robot.joint_names if n not in mapping]
    if missing:
        raise KeyError(f"joint_vector: robot {robot.name!r} needs joints {missing} which are missing "
                       f"(given: {sorted(mapping)}; required: {list(robot.joint_names)})")
    return np.asarray([float(mapping[n]) for n in robot.joint_names], np.float32)
