"""Depth-camera simulator: ray-cast ToF depth of the posed robot, analytic objects and room
planes, sensor noise, scenarios and ground truth.

* :mod:`.render` - analytic ray casting (sphere, capsule, cylinder, box, convex hull, plane)
  for N pinhole cameras; the scene is data, one compiled renderer for every scenario.
* :mod:`.noise` - ToF effects: depth noise (sigma = 1 % of depth), dropouts, flying pixels,
  range limits; seeded.
* :mod:`.scene` - object shapes and motions (true spherical pendulum, splines, constant
  velocity with jumps, approach to a robot link, ballistic flight, paths carried by a link).
* :mod:`.scenarios` - ``configs/scenarios/*.yaml`` -> validated :class:`Scenario`
  (:mod:`.schema`: the key-path-naming validation helpers).
* :mod:`.timing` - per-camera capture rate, phase and dropouts -> capture stamps.
* :mod:`.visual` - draw the robot from another model (URDF visual meshes or primitives)
  than the one the tracker filters with.
* :mod:`.robot_motion` - the joint trajectory, clearances to the moving robot, robot-relative
  motions.
* :mod:`.simulate` - ``simulate(scenario) -> Recording`` with ``GroundTruth`` (the name
  ``jaxtrack.sim.simulate`` is the function; the module is
  ``importlib.import_module("jaxtrack.sim.simulate")``).

The renderer is ``jaxtrack.sim.render.render`` (the submodule keeps its name).
"""

from .noise import NoiseParams, apply_noise  # noqa: F401
from .render import (  # noqa: F401
    NO_HIT,
    OBJECT_ID_BASE,
    PLANE_ID_BASE,
    Scene,
    intrinsics_from_fov,
)
from .scenarios import Scenario, ScenarioError, list_scenarios, load_scenario, parse_scenario  # noqa: F401
from .simulate import object_clearance, simulate  # noqa: F401
from .timing import CameraTiming, capture_stamps  # noqa: F401
