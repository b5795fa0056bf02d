"""Robot model: URDF -> jitted forward kinematics -> signed distance -> self-filter.

Public interface (see the docstrings for shapes):

* ``load_robot(source, package_map=None, verbose=False)`` -> ``Robot``
* ``forward_kinematics(robot, q)`` -> (L,4,4); ``joint_vector(robot, positions)`` -> (J,)
* ``robot_shapes(robot, transforms, margin, scale)`` -> ``Shapes`` (world frame)
* ``shapes_signed_distance(shapes, points)`` -> (N,)
* ``robot_signed_distance(robot, transforms, points, margin, scale)`` -> (N,)
* ``link_distances(robot, transforms, points)`` -> (N, L)
* ``box_link_distances(robot, transforms, box_min, box_max, scale)`` -> (M, L) + closest points
* ``self_filter(robot, transforms, points, valid, margin, scale)`` -> (keep, sdf)
  (``options=DistanceOptions(strategy, band, capacity)``: how the distance is evaluated)
"""

from .filter import (  # noqa: F401
                     CULL_CAPACITY,
                     EXACT_BAND,
                     DistanceOptions,
                     box_link_distances,
                     link_distances,
                     robot_shapes,
                     robot_signed_distance,
                     self_filter,
)
from .geometry import shapes_signed_distance  # noqa: F401
from .kinematics import (  # noqa: F401
                     JOINT_FIXED,
                     JOINT_PRISMATIC,
                     JOINT_REVOLUTE,
                     LinkGeometry,
                     Robot,
                     forward_kinematics,
                     joint_vector,
)
from .urdf import URDFError, URDFWarning, builtin_path, builtin_robots, load_robot  # noqa: F401

__all__ = [
    "Robot",
    "LinkGeometry",
    "load_robot",
    "builtin_robots",
    "builtin_path",
    "forward_kinematics",
    "joint_vector",
    "robot_shapes",
    "shapes_signed_distance",
    "robot_signed_distance",
    "link_distances",
    "box_link_distances",
    "self_filter",
    "URDFError",
    "URDFWarning",
    "EXACT_BAND",
    "CULL_CAPACITY",
    "DistanceOptions",
]
