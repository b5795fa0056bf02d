"""Shared types of the pipeline: everything else stands on this module.

Conventions:

* ``Config`` is static: a frozen, hashable dataclass of capacities, grid dimensions and
  modes. Changing it recompiles the step; that is expected.
* ``Params`` is traced: a pytree of ``jax.Array`` leaves holding every threshold and
  coefficient a user might tune. ``vmap`` over it to sweep parameters.
* ``Frame``, ``TrackerState``, ``Output`` and the tables inside them are pytrees of
  fixed-shape arrays. Every variable-count thing has a capacity and a validity mask;
  ids use -1 for an empty slot.
* Stamps inside the step are float32 seconds relative to a time base the host re-anchors
  (``jaxtrack.timebase``): float32's spacing grows with the value (0.43 ms at one hour), so
  the anchor moves before it matters; absolute nanosecond stamps stay on the host.

Shapes: ``C`` cameras of ``H x W`` pixels, ``N`` points, ``J`` joints, ``L`` links,
``K`` cluster slots, ``M`` track slots.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any, Optional

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .params import AssociationParams, FilterParams, LifeParams, Params, PerceptionParams  # the traced parameters
from .pytree import pytree_dataclass  # the one pytree idiom of the package

__all__ = [
    "ASSIGNMENT_MODES", "VOLUME_MODES", "TRACK_EMPTY", "TRACK_TENTATIVE", "TRACK_CONFIRMED", "TRACK_COASTING",
    "STATUS_NAMES", "GATING_MODES", "MOTION_MODELS", "Q_MODELS", "pytree_dataclass", "PerceptionParams", "AssociationParams", "FilterParams",
    "LifeParams", "VoxelTable", "PerceptionCounts", "TrackCounts", "Config", "Params", "Frame", "Shapes",
    "ClusterTable", "TrackerState", "TrackTable", "Counts", "Output"]

ASSIGNMENT_MODES = ("greedy", "paper")
Q_MODELS = ("scaled", "cwna")
MOTION_MODELS = ("cv", "ca", "imm")  # Config.motion: constant velocity (the paper's), constant acceleration, both mixed
VOLUME_MODES = ("voxels", "bbox", "moments")

GATING_MODES = ("fixed", "mahalanobis")

# Track status codes (Output.tracks.status)
TRACK_EMPTY = 0
TRACK_TENTATIVE = 1      # not yet min_hits matches
TRACK_CONFIRMED = 2      # confirmed and updated by a measurement this frame
TRACK_COASTING = 3       # confirmed, no measurement this frame: position predicted
STATUS_NAMES = ("empty", "tentative", "confirmed", "coasting")


# --------------------------------------------------------------------------------------
# Static configuration
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Config:
    """Static, shape-deciding settings (hashable; a change recompiles).

    Attributes:
      num_cameras, image_height, image_width: depth input shape (C, H, W). ``num_cameras=0``
        means the frame carries no depth images.
      max_points: capacity N of the optional point input ``Frame.points`` (0 = none).
      voxel_size: edge of a clustering voxel in metres; this is the cluster tolerance
        (two points are in one cluster when a chain of 26-connected occupied voxels joins
        them). A single-linkage distance threshold ``t`` corresponds to ``voxel_size ~ t``:
        points closer than ``voxel_size`` always fall in the same or adjacent voxels, points
        further apart than ``2*sqrt(3)*voxel_size`` never link directly.
      grid_origin: base-frame coordinates (m) of the grid's minimum corner.
      grid_shape: number of voxels per axis. Default 4 m x 4 m x 2.5 m at 0.05 m.
      max_voxels: capacity for occupied voxels (overflow counted).
      max_clusters: K cluster slots (largest first, overflow counted).
      max_tracks: M track slots (oldest first, overflow counted).
      assignment: ``"greedy"`` (one-to-one, best gated distance first) or ``"paper"``
        (Algorithm 1 as written: first admissible cluster in slot order; one cluster may
        serve several tracks).
      volume_mode: the paper's cluster volume V (the paper does not define it):
        ``"voxels"`` (occupied-voxel volume, n_voxels * voxel_size**3), ``"bbox"``
        (axis-aligned bounding-box volume of the points) or ``"moments"`` (volume of the
        uniform box with the points' second moments, sqrt(12)^3 sqrt(det cov)). ``moments``
        is the default: it changes smoothly as an object moves, where voxel counts jump by
        whole voxels and bounding boxes by single noisy points, and the paper's
        f_V = 0.2 gate then splits tracks (measured on the paper scenario, see README).
      point_labels: also return the per-point cluster label (N_total,) in ``Output``.
      q_model: process noise model of the Kalman filter: ``"scaled"`` (the paper's
        diag(q_diag) per nominal period, scaled by dt/dt_nominal) or ``"cwna"`` (continuous
        white-noise acceleration, exactly composable over dropped frames); see kalman.py.
      motion: ``"cv"`` (constant velocity, the paper's; state [p; v]), ``"ca"`` (constant
        acceleration, state [p; v; a], ``FilterParams.q_acc``: no lag on a swing; kalman.py)
        or ``"imm"`` (both, mixed by their probabilities each frame; imm.py).
      gating: ``"fixed"`` (the paper's gates: d_th1/d_th2 on the distance to
        ``p(r) + v(r) T``, f_V, f_n) or ``"mahalanobis"`` (the Kalman prediction gated on
        the innovation covariance, ``gate_chi2``, or on the overlap of the predicted and
        the measured bounding boxes; no size gates); see associate.py.
      split_merges: when one cluster is the best candidate of two or more confirmed tracks,
        split its voxels between them by their predictions (every track keeps its
        measurement through a merge), and fold unmatched clusters that only one track
        admits into that track's measurement (fragments of one object); see tracks.py.
      background: static scenery removal (``jaxtrack.background.Background``, or the path of
        its ``.npz``): a frozen occupancy model and/or support planes applied between the
        self-filter and the clustering; None = off. A different model recompiles the step.
    """

    num_cameras: int = 4
    image_height: int = 171
    image_width: int = 224
    max_points: int = 0
    voxel_size: float = 0.05
    grid_origin: tuple[float, float, float] = (-2.0, -2.0, -0.5)
    grid_shape: tuple[int, int, int] = (80, 80, 60)
    max_voxels: int = 8192
    max_clusters: int = 64
    max_tracks: int = 32
    assignment: str = "greedy"
    volume_mode: str = "moments"
    point_labels: bool = False
    q_model: str = "scaled"
    motion: str = "cv"
    gating: str = "mahalanobis"
    split_merges: bool = True
    background: Optional[Any] = None

    def __post_init__(self):
        if self.background is not None:
            from .background import Background, load

            if isinstance(self.background, (str, os.PathLike)):
                object.__setattr__(self, "background", load(self.background))
            elif not isinstance(self.background, Background):
                raise ValueError(f"config.background must be a jaxtrack.background.Background or a .npz path, "
                                 f"got {type(self.background).__name__}")
        for name, allowed in (("gating", GATING_MODES), ("q_model", Q_MODELS), ("motion", MOTION_MODELS),
                              ("assignment", ASSIGNMENT_MODES), ("volume_mode", VOLUME_MODES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"config.{name} must be one of {allowed}, got {getattr(self, name)!r}")
        for name in ("num_cameras", "image_height", "image_width", "max_points"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"config.{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("max_voxels", "max_clusters", "max_tracks"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"config.{name} must be >= 1, got {getattr(self, name)!r}")
        if self.num_cameras == 0 and self.max_points == 0:
            raise ValueError("config needs depth cameras (num_cameras > 0) or a point input (max_points > 0)")
        if not self.voxel_size > 0:
            raise ValueError(f"config.voxel_size must be > 0, got {self.voxel_size!r}")
        if len(self.grid_origin) != 3 or len(self.grid_shape) != 3:
            raise ValueError("config.grid_origin and config.grid_shape need 3 entries (x, y, z)")
        if any(int(s) < 1 for s in self.grid_shape):
            raise ValueError(f"config.grid_shape entries must be >= 1, got {self.grid_shape!r}")
        object.__setattr__(self, "grid_origin", tuple(float(v) for v in self.grid_origin))
        object.__setattr__(self, "grid_shape", tuple(int(v) for v in self.grid_shape))

    @property
    def num_depth_points(self) -> int:
        return self.num_cameras * self.image_height * self.image_width

    @property
    def total_points(self) -> int:
        """Length of the flat point array the step works on (depth pixels + point input)."""
        return self.num_depth_points + self.max_points

    @property
    def num_sources(self) -> int:
        """Point sources the cluster table counts points of: each camera, plus the point
        input when there is one (at least 1)."""
        return max(1, self.num_cameras + (1 if self.max_points else 0))

    @property
    def grid_max(self) -> tuple[float, float, float]:
        return tuple(o + s * self.voxel_size for o, s in zip(self.grid_origin, self.grid_shape))

    def replace(self, **kw) -> "Config":
        return dataclasses.replace(self, **kw)



# --------------------------------------------------------------------------------------
# Input
# --------------------------------------------------------------------------------------


@pytree_dataclass
class Frame:
    """One tick of input. Depth images, a point cloud, or both (concatenated in the step).

    Attributes:
      stamp: () float32 seconds since the start of the recording.
      joints: (J,) float32 joint positions in the robot's joint order (see
        ``jaxtrack.robot.joint_vector`` to map a name -> position dict).
      depth: (C, H, W) float32 metres along the optical axis; 0, NaN and inf are invalid.
      intrinsics: (C, 4) float32 pinhole [fx, fy, cx, cy] in pixels.
      extrinsics: (C, 4, 4) float32 camera-to-base transforms (optical frame: x right,
        y down, z forward).
      camera_valid: (C,) bool; a missing camera message masks that camera for the frame.
      points: (N, 3) float32 points already in the base frame.
      valid: (N,) bool validity mask of ``points``.
      camera_stamp: (C,) float32 capture stamp of each camera's image, same time base as
        ``stamp`` (the reader fills it; a masked camera carries the tick's stamp), or None.
      camera_joints: (C, J) float32 joint positions at each camera's capture stamp, or None;
        when given, the self-filter poses the robot per camera (``perceive``).

    ``Frame.from_points`` and ``Frame.from_depth`` build a frame from a cloud of any size
    or from depth images, padded and masked to a config's capacities.
    """

    stamp: Float[Array, ""]
    joints: Float[Array, "J"]
    depth: Optional[Float[Array, "C H W"]] = None
    intrinsics: Optional[Float[Array, "C 4"]] = None
    extrinsics: Optional[Float[Array, "C 4 4"]] = None
    camera_valid: Optional[Bool[Array, "C"]] = None
    points: Optional[Float[Array, "N 3"]] = None
    valid: Optional[Bool[Array, "N"]] = None
    camera_stamp: Optional[Float[Array, "C"]] = None
    camera_joints: Optional[Float[Array, "C J"]] = None

    @staticmethod
    def from_points(points, capacity, stamp=0.0, joints=(), valid=None) -> "Frame":
        """A point-cloud frame: ``points`` (N, 3) in the base frame, any N <= ``capacity``,
        padded to ``(capacity, 3)`` with a validity mask. ``capacity`` is an int or a Config
        (its ``max_points``; it must take clouds, ``num_cameras: 0``). ``stamp`` is seconds
        (float) or int nanoseconds; ``joints`` (J,). Non-finite points are masked."""
        from .frames import frame_from_points

        return frame_from_points(points, capacity, stamp, joints, valid)

    @staticmethod
    def from_depth(depth, intrinsics, extrinsics, stamp=0.0, joints=(), config=None, camera_valid=None) -> "Frame":
        """A depth frame: ``depth`` (C, H, W) or (H, W) metres, ``intrinsics`` (C, 4) or (4,),
        ``extrinsics`` (C, 4, 4) or (4, 4); with ``config``, images smaller than its
        ``image_height x image_width`` are padded with 0 (= invalid) and the camera count
        is checked; a frame that does not fit raises a ``ValueError`` naming the key."""
        from .frames import frame_from_depth

        return frame_from_depth(depth, intrinsics, extrinsics, stamp, joints, config, camera_valid)


# --------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------


@pytree_dataclass
class Shapes:
    """World-frame analytic solids, padded per kind; the common currency of the robot
    model (``jaxtrack.robot.robot_shapes``), the signed-distance code and the simulator.

    Each kind may have zero entries (arrays with a leading 0 dimension). ``*_id`` is the
    owning link index (robot) or object id (simulator).

    Attributes:
      sphere_center (S,3), sphere_radius (S,), sphere_id (S,)
      capsule_a, capsule_b (Cp,3) segment end points, capsule_radius (Cp,), capsule_id
      cylinder_a, cylinder_b (Cy,3) centres of the flat caps, cylinder_radius (Cy,), cylinder_id
      box_center (B,3), box_rotation (B,3,3) whose columns are the box axes in the world,
        box_half (B,3) half extents, box_id (B,)
      hull_normal (Hn,F,3) outward unit normals, hull_offset (Hn,F): inside where
        ``normal . x <= offset`` for every face; padded faces have normal 0, offset 1e9 —
        hull_id (Hn,)
    """

    sphere_center: Float[Array, "S 3"]
    sphere_radius: Float[Array, "S"]
    sphere_id: Int[Array, "S"]
    capsule_a: Float[Array, "Cp 3"]
    capsule_b: Float[Array, "Cp 3"]
    capsule_radius: Float[Array, "Cp"]
    capsule_id: Int[Array, "Cp"]
    cylinder_a: Float[Array, "Cy 3"]
    cylinder_b: Float[Array, "Cy 3"]
    cylinder_radius: Float[Array, "Cy"]
    cylinder_id: Int[Array, "Cy"]
    box_center: Float[Array, "B 3"]
    box_rotation: Float[Array, "B 3 3"]
    box_half: Float[Array, "B 3"]
    box_id: Int[Array, "B"]
    hull_normal: Float[Array, "Hn F 3"]
    hull_offset: Float[Array, "Hn F"]
    hull_id: Int[Array, "Hn"]

    @staticmethod
    def empty(num_faces: int = 1) -> "Shapes":
        z3 = np.zeros((0, 3), np.float32)
        z = np.zeros((0,), np.float32)
        zi = np.zeros((0,), np.int32)
        return Shapes(z3, z, zi, z3, z3, z, zi, z3, z3, z, zi, z3, np.zeros((0, 3, 3), np.float32), z3, zi,  # kind by kind
                      np.zeros((0, num_faces, 3), np.float32), np.zeros((0, num_faces), np.float32), zi)


# --------------------------------------------------------------------------------------
# Per-frame tables
# --------------------------------------------------------------------------------------


@pytree_dataclass
class ClusterTable:
    """K cluster slots, largest (most points) first.

    Attributes:
      centroid (K,3): mean of the cluster's points (the paper's p).
      n_points (K,) int32: number of points (the paper's n).
      n_voxels (K,) int32: number of occupied voxels.
      volume (K,): the paper's V, per ``Config.volume_mode``.
      bbox_min, bbox_max (K,3): axis-aligned bounds of the points.
      robot_distance (K,): minimum signed distance of the cluster's points to the robot
        surface (inf where no robot).
      camera_points (K,S) int32: the cluster's points per source (camera c is source c;
        the point input is source ``num_cameras``), ``S = Config.num_sources``.
      valid (K,) bool.
      edge_points (K,) int32, optional: the cluster's points on an edge of its view -- on
        the image border, or next to a pixel nearer to the camera by more than a voxel
        (something in front hides the rest): where the object is cut off, not where it ends.
      edge_centroid (K,3), optional: the mean of those points (0 where none).
      robot_reach (K,), optional: the largest signed distance of its points to the robot.
      margin (K,), optional: the self-filter's margin at the cluster's range.
      group (K,) int32, optional: the lowest slot of its robot-bridge group, one object the
        arm cuts in pieces (:func:`jaxtrack.cluster.robot_bridges`; alone: its own slot).
      covariance (K,3,3), optional: the covariance of the cluster's points about its
        centroid (divided by n; 0 for empty slots): the spread of what is seen, which a
        view cut off on one side narrows along the cut.
      shape_cov (K,3,3), shape_m3 (K,3), shape_m4 (K,), optional: the central moments
        ``E[d d^T]``, ``E[d |d|^2]``, ``E[|d|^4]`` of its points ``d`` about the centroid
        with the depth noise's expected share removed (:func:`jaxtrack.cluster._covariance`):
        the moments of the surface itself, which a sphere is fitted to
        (:mod:`jaxtrack.sphere`). 0 for empty slots and for the parts of a split cluster.
    """

    centroid: Float[Array, "K 3"]
    n_points: Int[Array, "K"]
    n_voxels: Int[Array, "K"]
    volume: Float[Array, "K"]
    bbox_min: Float[Array, "K 3"]
    bbox_max: Float[Array, "K 3"]
    robot_distance: Float[Array, "K"]
    camera_points: Int[Array, "K S"]
    valid: Bool[Array, "K"]
    edge_points: Optional[Int[Array, "K"]] = None
    edge_centroid: Optional[Float[Array, "K 3"]] = None
    robot_reach: Optional[Float[Array, "K"]] = None
    margin: Optional[Float[Array, "K"]] = None
    group: Optional[Int[Array, "K"]] = None
    covariance: Optional[Float[Array, "K 3 3"]] = None
    shape_cov: Optional[Float[Array, "K 3 3"]] = None
    shape_m3: Optional[Float[Array, "K 3"]] = None
    shape_m4: Optional[Float[Array, "K"]] = None


@pytree_dataclass
class VoxelTable:
    """The occupied voxels of one frame (V = ``Config.max_voxels`` slots).

    Attributes:
      cell (V,) int32: linear grid cell ``i + gx*(j + gy*k)``.
      count (V,) int32: points in the voxel (0 for unused slots and voxels in no cluster).
      cluster (V,) int32: cluster slot of the voxel, -1 for none.
    """

    cell: Int[Array, "V"]
    count: Int[Array, "V"]
    cluster: Int[Array, "V"]


@pytree_dataclass
class TrackerState:
    """The filter's memory across frames: M track slots plus counters.

    No absolute time is kept per track: only elapsed seconds, so float32 precision does
    not degrade with the recording's length (``last_stamp`` is the one stamp; the host may
    re-anchor it).

    Attributes:
      x (M,n): state [p; v] (n 6) or [p; v; a] (n 9, motion ca or imm); P (M,n,n): covariance.
      z_last (M,3): centroid of the last measurement (the paper's p(r)).
      since_update (M,): seconds since that measurement. The fixed gates predict
        ``p(r) + v(r) * since_update`` (the corrected Algorithm 1 distance).
      hidden (M,): the part of ``since_update`` spent where only cameras without data could
        see the track (a drop-out: no evidence the object left; ``LifeParams.max_hidden``).
      volume (M,), n_points (M,) int32: the last measurement's V and n.
      n_ref (M,): the object's remembered largest visible point count (decayed like the
        extent): a measurement with far fewer points is a partial view.
      box_lo, box_hi (M,3): the track's box relative to its position (``box_lo <= 0 <=
        box_hi``): the object's remembered extent (``AssociationParams.extent_memory``).
      view (M,S): the fraction of the last measurement's points per source camera.
      whole (M,) bool: the last measurement of a cluster of its own was a whole view (no
        point on an edge of the view): the remembered box is the object's extent
        (:mod:`jaxtrack.resegment`).
      spread (M,3,3): the covariance of the points of the last view that was not cut off
        (``ClusterTable.covariance``): the object's remembered spread, against which a cut
        view's shortfall along the cut is measured (:func:`jaxtrack.measure.cut_anchored`).
      round_views (M,) int32: whole views in a row in which the object fitted a sphere
        (:func:`jaxtrack.sphere.is_round`); radius (M,): the running mean of their radii (0
        unknown); sphered (M,) bool: the track's position is its object's centre, not its
        visible centroid (a round object, :mod:`jaxtrack.sphere`); offset (M,3): from the
        last such view's other measurement to its fitted centre.
      id (M,) int32: unique id, -1 for an empty slot; never reused within a run.
      age (M,) int32: frames since birth; hits: frames with a measurement; missed:
        consecutive frames without one.
      alive (M,) bool; has_velocity (M,) bool (true after the second observation).
      next_id () int32; frame_index () int32; last_stamp () float32 (seconds).
      modes: ``motion: imm`` only (else None): the per-model estimates
        (``jaxtrack.imm.Modes``), of which ``x``/``P`` are the combination.
    """

    x: Float[Array, "M n"]
    P: Float[Array, "M n n"]
    z_last: Float[Array, "M 3"]
    since_update: Float[Array, "M"]
    hidden: Float[Array, "M"]
    volume: Float[Array, "M"]
    n_points: Int[Array, "M"]
    n_ref: Float[Array, "M"]
    box_lo: Float[Array, "M 3"]
    box_hi: Float[Array, "M 3"]
    view: Float[Array, "M S"]
    whole: Bool[Array, "M"]
    spread: Float[Array, "M 3 3"]
    round_views: Int[Array, "M"]
    radius: Float[Array, "M"]
    sphered: Bool[Array, "M"]
    offset: Float[Array, "M 3"]
    id: Int[Array, "M"]
    age: Int[Array, "M"]
    hits: Int[Array, "M"]
    missed: Int[Array, "M"]
    alive: Bool[Array, "M"]
    has_velocity: Bool[Array, "M"]
    next_id: Int[Array, ""]
    frame_index: Int[Array, ""]
    last_stamp: Float[Array, ""]
    modes: Optional[Any] = None

    @staticmethod
    def init(max_tracks: int, num_sources: int = 1, state_size: int = 6, modes=None) -> "TrackerState":
        m, s, n = int(max_tracks), int(num_sources), int(state_size)  # n: kalman.state_size
        z3, f, i = jnp.zeros((m, 3), jnp.float32), jnp.zeros((m,), jnp.float32), jnp.zeros((m,), jnp.int32)
        return TrackerState(
            x=jnp.zeros((m, n), jnp.float32), P=jnp.tile(jnp.eye(n, dtype=jnp.float32), (m, 1, 1)),
            z_last=z3, since_update=f, hidden=f, volume=f, n_points=i, n_ref=f, box_lo=z3, box_hi=z3,
            view=jnp.zeros((m, s), jnp.float32), whole=jnp.zeros((m,), bool), spread=jnp.zeros((m, 3, 3), jnp.float32),
            round_views=i, radius=f, sphered=jnp.zeros((m,), bool), offset=z3,
            id=jnp.full((m,), -1, jnp.int32), age=i, hits=i, missed=i,
            alive=jnp.zeros((m,), bool), has_velocity=jnp.zeros((m,), bool),
            next_id=jnp.asarray(0, jnp.int32), frame_index=jnp.asarray(0, jnp.int32),
            last_stamp=jnp.asarray(0.0, jnp.float32), modes=modes,
        )


@pytree_dataclass
class TrackTable:
    """Per-track output after the frame's update (M slots).

    Attributes:
      id (M,) int32 (-1 empty), status (M,) int32 (``TRACK_EMPTY``, ``TRACK_TENTATIVE``,
      ``TRACK_CONFIRMED`` = confirmed and measured this frame, ``TRACK_COASTING`` =
      confirmed, predicted without a measurement this frame; names in ``STATUS_NAMES``),
      position (M,3), velocity (M,3), velocity_valid (M,) bool,
      position_std (M,3), velocity_std (M,3): sqrt of the covariance diagonal,
      n_points (M,) int32, volume (M,), age, hits, missed (M,) int32,
      time_since_update (M,) float32 seconds since the last measurement (0 when measured),
      cluster (M,) int32: index of the cluster slot that measured the track this frame
        (the largest one when fragments were merged or a cluster was split), -1 if none,
      robot_distance (M,): min distance of the matched cluster's points to the robot; for
        an alive track without a cluster this frame (coasting), the distance of its
        predicted box (position + the state's box_lo/box_hi) to the robot (filled by
        ``pipeline.step``); inf only without a robot.

    Filled by ``pipeline.step`` (``jaxtrack.clearance``; None from ``tracks.step`` alone):
      covariance (M,6,6): the state covariance of [p; v] (0 for empty slots; any motion).
      link_distance (M,L): signed distance of the track's box (position + the last
        measurement's extent) to each robot link (inf: link without geometry).
      nearest_link (M,) int32: index into ``robot.link_names`` of the nearest link (-1 none).
      point_object (M,3), point_robot (M,3): closest points on the object's box and on the
        nearest link (base frame).
    """

    id: Int[Array, "M"]
    status: Int[Array, "M"]
    position: Float[Array, "M 3"]
    velocity: Float[Array, "M 3"]
    velocity_valid: Bool[Array, "M"]
    position_std: Float[Array, "M 3"]
    velocity_std: Float[Array, "M 3"]
    n_points: Int[Array, "M"]
    volume: Float[Array, "M"]
    age: Int[Array, "M"]
    hits: Int[Array, "M"]
    missed: Int[Array, "M"]
    time_since_update: Float[Array, "M"]
    cluster: Int[Array, "M"]
    robot_distance: Float[Array, "M"]
    covariance: Optional[Float[Array, "M 6 6"]] = None
    link_distance: Optional[Float[Array, "M L"]] = None
    nearest_link: Optional[Int[Array, "M"]] = None
    point_object: Optional[Float[Array, "M 3"]] = None
    point_robot: Optional[Float[Array, "M 3"]] = None


@pytree_dataclass
class PerceptionCounts:
    """What perception took and dropped this frame (int32 scalars).

    points_in (all pixel + point slots offered), invalid (0/NaN/inf or masked camera/point),
    out_of_range (outside [range_min, range_max]), outside_crop, flying (mixed pixels between
    two surfaces, ``PerceptionParams.flying_angle``), on_robot, on_background (in a
    learned background voxel), on_plane (on a support plane, not already background), outside_grid,
    clustered (points in a valid cluster), noise (points in clusters below
    min_cluster_points), voxels_dropped (points whose voxel did not fit max_voxels),
    clusters (valid clusters found), clusters_dropped (valid clusters beyond K).
    """

    points_in: Int[Array, ""]
    invalid: Int[Array, ""]
    out_of_range: Int[Array, ""]
    outside_crop: Int[Array, ""]
    flying: Int[Array, ""]
    on_robot: Int[Array, ""]
    on_background: Int[Array, ""]
    on_plane: Int[Array, ""]
    outside_grid: Int[Array, ""]
    clustered: Int[Array, ""]
    noise: Int[Array, ""]
    voxels_dropped: Int[Array, ""]
    clusters: Int[Array, ""]
    clusters_dropped: Int[Array, ""]


@pytree_dataclass
class TrackCounts:
    """What tracking did this frame (int32 scalars, float32 for the innovation sums).

    tracks_alive (after the frame), tracks_born, tracks_died, tracks_dropped (unmatched
    clusters that found no free slot), matched (tracks updated by a measurement),
    coasting (confirmed tracks predicted without one), split (clusters shared by two or
    more confirmed tracks and split between them), fragments (clusters folded into the
    one track that admitted them), dt_invalid (1 when the frame's stamp was not finite
    or went backwards: the step then predicts over dt = 0), duplicates (tracks deleted as
    a second track of an object another track already follows).

    Innovation statistics (:func:`jaxtrack.kalman.innovation_stats`) summed over the
    updates of tracks that were confirmed before the frame and measured in it: innov_n
    (their number), nis_sum (normalised innovation squared), nll_sum (Gaussian negative
    log-likelihood of the innovations, nats), pred_err_sum (one-step prediction error
    ``|z - H x_pred|``, m), nis_in_band (updates whose NIS lies in the 95 % chi-square(3)
    band, :data:`jaxtrack.kalman.NIS_BAND`). The label-free objectives of ``jaxtrack tune``
    and ``jaxtrack fit`` are built from them.
    """

    tracks_alive: Int[Array, ""]
    tracks_born: Int[Array, ""]
    tracks_died: Int[Array, ""]
    tracks_dropped: Int[Array, ""]
    matched: Int[Array, ""]
    coasting: Int[Array, ""]
    split: Int[Array, ""]
    fragments: Int[Array, ""]
    dt_invalid: Int[Array, ""]
    duplicates: Int[Array, ""]
    innov_n: Int[Array, ""]
    nis_sum: Float[Array, ""]
    nll_sum: Float[Array, ""]
    pred_err_sum: Float[Array, ""]
    nis_in_band: Int[Array, ""]


def _py_scalar(v) -> int | float:
    """A 0-d array as a Python int (integer dtype) or float."""
    a = np.asarray(v)
    return int(a) if np.issubdtype(a.dtype, np.integer) else float(a)


@pytree_dataclass
class Counts:
    """Per-frame counts of every stage: ``perception`` (:class:`PerceptionCounts`) and
    ``tracks`` (:class:`TrackCounts`). Their fields read directly too
    (``counts.on_robot``, ``counts.tracks_born``); :meth:`as_dict` is the flat form."""

    perception: PerceptionCounts
    tracks: TrackCounts

    def __getattr__(self, name):
        # Only called when normal lookup fails: forward flat names to the groups.
        if name in ("perception", "tracks") or name.startswith("__"):
            raise AttributeError(name)
        for part in (object.__getattribute__(self, "perception"), object.__getattribute__(self, "tracks")):
            if name in {f.name for f in dataclasses.fields(part)}:
                return getattr(part, name)
        raise AttributeError(f"Counts has no field {name!r}")

    @staticmethod
    def field_names() -> tuple[str, ...]:
        return tuple(f.name for c in (PerceptionCounts, TrackCounts) for f in dataclasses.fields(c))

    def as_dict(self) -> dict[str, int | float]:
        """Flat ``{name: value}``: int for the counts, float for the innovation sums."""
        return {n: _py_scalar(getattr(self, n)) for n in self.field_names()}


@pytree_dataclass
class Output:
    """What one step returns besides the new state.

    Attributes:
      stamp (): the frame's stamp.
      tracks: TrackTable (M slots).
      clusters: ClusterTable (K slots).
      counts: Counts.
      labels: (N_total,) int32 per-point cluster slot (-1 = none), only when
        ``Config.point_labels``; else None.
    """

    stamp: Float[Array, ""]
    tracks: TrackTable
    clusters: ClusterTable
    counts: Counts
    labels: Optional[Int[Array, "N"]] = None
