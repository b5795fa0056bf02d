"""Traced parameters: every threshold and coefficient a user might tune, grouped by the
pipeline stage that reads them (``Params.perception``, ``association``, ``filter``,
``life``). A pytree of ``jax.Array`` leaves: ``vmap`` over it to sweep parameters. YAML
keys are flat (``Params.from_flat``, ``Params.field_names``); :mod:`jaxtrack.types`
re-exports everything here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import field

import jax.numpy as jnp
from jaxtyping import Array

from .pytree import pytree_dataclass

__all__ = ["PerceptionParams", "AssociationParams", "FilterParams", "LifeParams", "PARAM_GROUPS", "Params"]


def _f(v):
    return field(default_factory=lambda: jnp.asarray(v, jnp.float32))


def _i(v):
    return field(default_factory=lambda: jnp.asarray(v, jnp.int32))


class _ParamGroup:
    """``replace`` for a parameter group, casting each value to its field's dtype."""

    def replace(self, **kw):
        return dataclasses.replace(self, **{k: jnp.asarray(v, getattr(self, k).dtype) for k, v in kw.items()})


@pytree_dataclass
class PerceptionParams(_ParamGroup):
    """What perception reads (deprojection cuts, self-filter, clustering).

    Attributes:
      range_min, range_max: valid depth range of the cameras (m), along the optical axis.
      crop_min, crop_max: (3,) workspace box in the base frame (the paper's ceiling cut is
        crop_max[2]; a floor or table is crop_min[2]).
      robot_margin: absolute padding (m) added to the robot's signed distance: points with
        ``sdf <= robot_margin + robot_sigmas * depth_noise * z`` are removed (``z`` the
        pixel's depth along its camera's optical axis; 0 for point-cloud input).
      depth_noise: the cameras' relative depth noise (standard deviation / depth along the
        ray; 0.01 = 1 %, typical of ToF and structured-light cameras): a robot pixel at
        depth ``z`` lands up to ``robot_sigmas * depth_noise * z`` off the robot's surface
        (2.5 cm per sigma at 2.5 m), farther than a fixed margin reaches -- those points
        would form clusters stuck to the arm.
      robot_sigmas: how many noise standard deviations the self-filter adds to its margin
        (3: 99.9 % of the robot's own pixels are removed). 0 turns it off (the paper's
        fixed margin).
      robot_scale: scale of each link's geometry about its own frame, scalar or (L,).
      robot_shell: how far (m) beyond the self-filter's margin the real robot may stick out
        of its model (cables, a tool, visual vs collision geometry): a cluster whose points
        all lie within its margin (``ClusterTable.margin``, which grows with the depth noise
        at its range) ``+ robot_shell`` of the robot (``ClusterTable.robot_reach``)
        is taken for a part of the robot and never starts a track nor makes one persist
        (it may still measure a track seen ``max(min_hits, 2)`` times: an object that
        reached the arm). 0 turns the rule off.
      flying_angle: degrees; the mixed-pixel ("flying pixel") filter. A depth pixel that
        straddles a depth discontinuity returns a blend of the near and the far surface and
        floats in the free space between them (time-of-flight cameras most of all). Such a
        pixel differs in depth from *both* of its neighbours along an image row (or column)
        by more than a surface seen ``flying_angle`` degrees off face-on would differ
        (``z * tan(flying_angle) / f`` for pixel spacing ``z / f``), plus three standard
        deviations of the depth noise of a difference (``3 * sqrt(2) * depth_noise * z``);
        it is removed before the self-filter and counted in ``PerceptionCounts.flying``.
        A silhouette's own pixels are kept (their inner neighbour lies on their surface);
        so is a surface seen at a grazing angle below ``flying_angle``. 90 turns the
        filter off (the paper's pipeline); point-cloud input has no image and is never filtered.
      min_cluster_points: clusters with fewer points are noise (not tracked).
      background_fraction: with ``Config.background``, a point is background when its voxel
        was occupied in at least this fraction of the learning frames (0.5).
      plane_distance: with ``Config.background`` planes, points within this distance (m) of a
        support plane (inside its extent) are removed; also the RANSAC inlier distance when
        planes are fitted (0.03: the depth noise band of a structured-light or ToF camera at
        1.5-2 m).
    """

    range_min: Array = _f(0.1)
    range_max: Array = _f(4.0)
    crop_min: Array = _f([-2.0, -2.0, 0.02])
    crop_max: Array = _f([2.0, 2.0, 2.0])
    robot_margin: Array = _f(0.02)
    depth_noise: Array = _f(0.01)
    robot_sigmas: Array = _f(3.0)
    robot_scale: Array = _f(1.0)
    robot_shell: Array = _f(0.05)
    flying_angle: Array = _f(70.0)
    min_cluster_points: Array = _i(10)
    background_fraction: Array = _f(0.5)
    plane_distance: Array = _f(0.03)


@pytree_dataclass
class AssociationParams(_ParamGroup):
    """Gates between a track's prediction and a cluster (see :mod:`jaxtrack.associate`).

    Attributes:
      d_th1: fixed gate (m) on the predicted distance when the track has a velocity (paper
        0.075; ``gating: fixed``).
      d_th2: fixed gate (m) when the track has no velocity yet (paper 0.2).
      f_V, f_n: relative gates on volume and point count: ``|V(c)-V(r)| < f_V*V(r)``
        (``gating: fixed`` only).
      gate_chi2: ``gating: mahalanobis``: a cluster is admissible when the squared
        Mahalanobis distance of its centroid under the innovation covariance
        ``S = P_pos + R`` is below this (3 degrees of freedom: 11.34 is the 99 % and 16.27
        the 99.9 % quantile), so the gate grows with a coasting or newborn track's
        uncertainty and shrinks as it settles.
      box_pad: ``gating: mahalanobis``: a cluster whose bounding box overlaps the track's
        predicted box (its last box moved by the predicted displacement) grown by this
        many metres is admissible too: the points of one object lie inside its extent
        wherever the visible-surface centroid jumps (camera handovers, partial views).
      extent_memory: seconds over which a track remembers its object's largest extent: the
        track's box (``box_lo``/``box_hi`` about its position) is, per side and axis, the
        larger of the measured one and the remembered one decayed by ``exp(-dt /
        extent_memory)``, so a partial view (an object leaving a camera's view, half
        hidden) does not shrink the box the next view is gated against or measured from.
    """

    d_th1: Array = _f(0.075)
    d_th2: Array = _f(0.2)
    f_V: Array = _f(0.2)
    f_n: Array = _f(0.2)
    gate_chi2: Array = _f(16.27)
    box_pad: Array = _f(0.05)
    extent_memory: Array = _f(1.0)


@pytree_dataclass
class FilterParams(_ParamGroup):
    """The Kalman filter (see :mod:`jaxtrack.kalman`).

    Attributes:
      dt_nominal: the camera period T_s (s); Q is given per T_s and scaled by dt/T_s.
      q_diag: (6,) process noise per nominal period, [pos x3, vel x3] (paper 0.1 and 10).
      r_diag: (3,) measurement noise of the centroid (paper 1, i.e. I_3 m^2).
      q_acc: (3,) ``Config.motion`` ``"ca"`` or ``"imm"`` only: the acceleration variance gained per
        nominal period ((m/s^2)^2), the spectral density of the continuous white jerk times
        ``dt_nominal``.
      p0_pos, p0_vel: initial state variances of a newborn track (m^2, (m/s)^2).
      p0_acc: ``motion: ca`` or ``imm`` only: the newborn's acceleration variance ((m/s^2)^2).
      imm_switch: ``motion: imm`` only: how often a track switches between the constant
        velocity and the constant acceleration model, per second (:func:`jaxtrack.imm.switch_matrix`).
      imm_quiet: ``motion: imm`` only: the constant-acceleration model's velocity noise as a
        share of ``q_diag``'s (1: both models share ``q_diag``). Below 1 the pair splits the
        work: the constant-acceleration model follows smooth accelerations (a swing, a fall)
        with little noise, the constant-velocity one keeps ``q_diag`` and takes over when the
        velocity jumps (a bounce, a hand that reverses) (:func:`jaxtrack.imm.transitions`).
        The tracker quiets only the tracks whose measurement is precise: those measured by a
        round object's centre (``sphered``, see ``round_fit``) and those whose last view of a
        cluster of their own was whole (``TrackerState.whole``); a track seen cut or in part
        keeps ``q_diag`` in both models, because a centroid that moves with the view by
        centimetres hides the quiet model's lag.
      view_gain: how much a change of view is allowed for (0 = never, the paper): the share
        of a measurement's jump taken as a change of view rather than motion when the cameras
        that see the object, or the number of its visible points, change sharply
        (:func:`jaxtrack.tracks.view_change`), and the scale of the extra measurement noise
        ``(view_gain * partial * half-size)^2`` of a partial view (``partial = 1 - n /
        n_ref``), whose visible-surface centroid is biased towards the visible side.
      face_gain: how much of the object a view cut off on one side lacks beyond its cut is
        added to its centroid along the cut, estimated from the cut points and the object's
        remembered spread (0 = centroid only, the paper; 1 = all; see
        :func:`jaxtrack.measure.cut_anchored`).
      cut_gain: the measurement noise along the cut of a view cut off on one side, in
        units of the object's remembered half-extent along it (0 = none, the paper; see
        :func:`jaxtrack.measure.cut_noise`): the filter predicts the motion along the cut
        and measures it across.
      round_fit: the largest misfit (rms radial deviation over the radius) at which a whole
        view is taken for a sphere; a track whose views are round is measured by its
        sphere's centre, which does not move when the view is cut off or changes camera
        (:mod:`jaxtrack.sphere`). 0 = never (the paper: centroids only).
    """

    dt_nominal: Array = _f(1.0 / 45.0)
    q_diag: Array = _f([1e-6, 1e-6, 1e-6, 0.1, 0.1, 0.1])
    r_diag: Array = _f([1e-4, 1e-4, 1e-4])
    q_acc: Array = _f([0.1, 0.1, 0.1])
    p0_pos: Array = _f(1e-4)
    p0_vel: Array = _f(9.0)
    p0_acc: Array = _f(4.0)
    imm_switch: Array = _f(1.0)
    imm_quiet: Array = _f(1.0)
    view_gain: Array = _f(1.0)
    face_gain: Array = _f(1.0)
    cut_gain: Array = _f(1.0)
    round_fit: Array = _f(0.1)


@pytree_dataclass
class LifeParams(_ParamGroup):
    """Track management in time (see :mod:`jaxtrack.tracks`).

    Attributes:
      max_coast: a confirmed track without a measurement is predicted ("coasting") for at
        most this many seconds, then deleted (the same behaviour at any frame rate).
      max_coast_tentative: the same for a track matched fewer than ``max(min_hits, 2)``
        times (tentative, or reported at first sight but not yet seen again), usually much
        shorter: a false cluster that is not seen again is dropped at once.
      max_hidden: seconds a confirmed or tentative track's coast may last beyond its limit
        while the cameras that could see it deliver nothing (a camera drop-out: no
        evidence the object left), see ``TrackerState.hidden``. 0: every second counts.
      min_hits: a track is confirmed (reported) after this many matched frames. 1: from
        the frame it is born in, as collision avoidance wants an obstacle the first time it
        is seen; until its second match it keeps ``max_coast_tentative``, so a one-frame
        false cluster is reported for that frame and gone by the third miss at 45 fps.
    """

    max_coast: Array = _f(0.6)
    max_coast_tentative: Array = _f(0.05)
    max_hidden: Array = _f(2.0)
    min_hits: Array = _i(1)


PARAM_GROUPS: dict[str, type] = {
    "perception": PerceptionParams,
    "association": AssociationParams,
    "filter": FilterParams,
    "life": LifeParams,
}
_GROUP_OF: dict[str, str] = {f.name: g for g, c in PARAM_GROUPS.items() for f in dataclasses.fields(c)}


@pytree_dataclass
class Params:
    """Every tunable threshold and coefficient, as traced arrays (vmap over any of them),
    grouped by the stage that reads it.

    Defaults are the shipped defaults (``configs/default.yaml``); ``configs/paper.yaml``
    holds exactly the paper's values. The
    YAML files and search spaces use the flat field names (``d_th1``, ``r_diag``, ...):
    :meth:`field_names`, :meth:`group_of`, :meth:`get`, :meth:`flat`, :meth:`from_flat`
    and :meth:`replace` work on those names.

    Attributes:
      perception: :class:`PerceptionParams` (only ``pipeline.perceive`` reads it, so a sweep
        that leaves it alone runs perception once per frame).
      association: :class:`AssociationParams`.
      filter: :class:`FilterParams`.
      life: :class:`LifeParams`.
    """

    perception: PerceptionParams = field(default_factory=PerceptionParams)
    association: AssociationParams = field(default_factory=AssociationParams)
    filter: FilterParams = field(default_factory=FilterParams)
    life: LifeParams = field(default_factory=LifeParams)

    @staticmethod
    def field_names() -> tuple[str, ...]:
        """The flat parameter names, group by group."""
        return tuple(_GROUP_OF)

    @staticmethod
    def group_of(name: str) -> str:
        """The group (``perception``, ``association``, ``filter``, ``life``) of a flat name."""
        try:
            return _GROUP_OF[name]
        except KeyError:
            raise KeyError(f"unknown parameter {name!r}; known: {sorted(_GROUP_OF)}") from None

    def get(self, name: str) -> Array:
        """The value of a flat parameter name."""
        return getattr(getattr(self, self.group_of(name)), name)

    def flat(self) -> dict[str, Array]:
        """``{flat name: value}`` for every parameter."""
        return {n: self.get(n) for n in _GROUP_OF}

    @classmethod
    def from_flat(cls, values: dict, base: "Params | None" = None) -> "Params":
        """Params from ``{flat name: value}``; missing names keep ``base`` (default Params())."""
        return (cls() if base is None else base).replace(**values)

    def replace(self, **kw) -> "Params":
        """A copy with flat-named parameters replaced (cast to each field's dtype)."""
        groups: dict[str, dict] = {}
        for k, v in kw.items():
            g = self.group_of(k)
            groups.setdefault(g, {})[k] = jnp.asarray(v, self.get(k).dtype)
        return dataclasses.replace(self, **{g: dataclasses.replace(getattr(self, g), **vals)
                                           for g, vals in groups.items()})
