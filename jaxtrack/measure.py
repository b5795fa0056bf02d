"""What each track is measured with in one frame, and how a view cut off on one side is read.

A track's measurement (:class:`Measurement`) is its cluster's centroid, point count, box,
per-camera counts, cut points and point covariance (:func:`direct`); the tracks that share a
merged cluster are measured on their own voxels (:func:`with_split`); fragments nobody else
took fold into their track's measurement (:func:`with_fragments`: count-weighted centroid,
union box, parallel-axis covariance).

A view cut off at an edge -- the image border, or a nearer surface in front -- shows part of
its object, and its centroid lies short of the object's along the cut:
:func:`cut_direction` finds the cut, :func:`cut_anchored` measures beyond it from the
object's remembered spread, and :func:`cut_noise` says how little the measurement is to be
trusted along it (README "Robust tracking", "Views cut off at an edge"). A round object is
measured by its centre instead (:func:`sphere_view`, :mod:`jaxtrack.sphere`).
"""

from __future__ import annotations

import itertools
import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from . import associate, sphere
from .types import ClusterTable, TrackerState, pytree_dataclass

__all__ = ["Measurement", "SLAB", "SphereView", "box_offsets", "cut_anchored", "cut_direction", "cut_noise", "direct", "sphere_view", "spread_known",
           "with_fragments", "with_split"]


@pytree_dataclass
class Measurement:
    """What each track is measured with this frame (M slots).

    Attributes:
      has (M,) bool; centroid (M,3); n_points (M,) int32; volume (M,); bbox_min,
      bbox_max (M,3); camera_points (M,S) int32; cluster (M,) int32 the cluster slot that
      carries it (-1 none); edge_points (M,) float, edge_centroid (M,3): its points on an
      edge of the view and their mean (``ClusterTable.edge_points``; 0 where unknown);
      covariance (M,3,3): the spread of its points (``ClusterTable.covariance``; 0 where
      unknown: the part of a split cluster, or a table without it).
      shape_cov (M,3,3), shape_m3 (M,3), shape_m4 (M,): its shape moments
      (``ClusterTable.shape_cov`` etc., what :mod:`jaxtrack.sphere` fits; 0 where unknown:
      the part of a split cluster, fragments folded in, a table without them).
    """

    has: Bool[Array, "M"]
    centroid: Float[Array, "M 3"]
    n_points: Int[Array, "M"]
    volume: Float[Array, "M"]
    bbox_min: Float[Array, "M 3"]
    bbox_max: Float[Array, "M 3"]
    camera_points: Int[Array, "M S"]
    cluster: Int[Array, "M"]
    edge_points: Float[Array, "M"]
    edge_centroid: Float[Array, "M 3"]
    covariance: Float[Array, "M 3 3"]
    shape_cov: Float[Array, "M 3 3"]
    shape_m3: Float[Array, "M 3"]
    shape_m4: Float[Array, "M"]


def spread_known(cov: Float[Array, "M 3 3"]) -> Bool[Array, "M"]:
    """(M,) the covariance is known (0 marks unknown: the part of a split cluster, a table
    without covariances)."""
    return jnp.trace(cov, axis1=-2, axis2=-1) > 0


def _covariances(clusters: ClusterTable, dtype):
    """(K,3,3): the table's point covariances (zeros when it has none)."""
    if clusters.covariance is None:
        return jnp.zeros(clusters.centroid.shape + (3,), dtype)
    return clusters.covariance.astype(dtype)


def _edges(clusters: ClusterTable, dtype):
    """(K,), (K,3): the table's edge points and their mean (zeros when it has none)."""
    if clusters.edge_points is None:
        return jnp.zeros(clusters.n_points.shape, dtype), jnp.zeros(clusters.centroid.shape, dtype)
    return clusters.edge_points.astype(dtype), clusters.edge_centroid.astype(dtype)


def _shape(clusters: ClusterTable, dtype):
    """(K,3,3), (K,3), (K,): the table's shape moments (zeros when it has none)."""
    if clusters.shape_cov is None or clusters.shape_m3 is None or clusters.shape_m4 is None:
        k = clusters.n_points.shape[0]
        return jnp.zeros((k, 3, 3), dtype), jnp.zeros((k, 3), dtype), jnp.zeros((k,), dtype)
    return clusters.shape_cov.astype(dtype), clusters.shape_m3.astype(dtype), clusters.shape_m4.astype(dtype)


def direct(track_cluster, clusters: ClusterTable, dtype) -> Measurement:
    c = jnp.clip(track_cluster, 0)
    en, ec = _edges(clusters, dtype)
    has = track_cluster >= 0
    sc, s3, s4 = _shape(clusters, dtype)
    return Measurement(has=has, centroid=clusters.centroid[c].astype(dtype),
                       n_points=clusters.n_points[c], volume=clusters.volume[c].astype(dtype),
                       bbox_min=clusters.bbox_min[c].astype(dtype), bbox_max=clusters.bbox_max[c].astype(dtype),
                       camera_points=clusters.camera_points[c], cluster=track_cluster,
                       edge_points=jnp.where(has, en[c], 0.0), edge_centroid=ec[c],
                       covariance=jnp.where(has[:, None, None], _covariances(clusters, dtype)[c], 0.0),
                       shape_cov=jnp.where(has[:, None, None], sc[c], 0.0), shape_m3=jnp.where(has[:, None], s3[c], 0.0),
                       shape_m4=jnp.where(has, s4[c], 0.0))


def with_split(meas: Measurement, share, split: associate.SplitMeasurement, clusters: ClusterTable,
                state: TrackerState) -> Measurement:
    """Tracks that share a cluster are measured on their own voxels (no voxels: none)."""
    sh = share >= 0
    s3 = sh[:, None]
    c = jnp.clip(share, 0)
    n_c = jnp.maximum(clusters.n_points[c], 1).astype(jnp.float32)
    cam = jnp.round(clusters.camera_points[c] * (split.n_points.astype(jnp.float32) / n_c)[:, None]).astype(jnp.int32)
    return Measurement(
        has=jnp.where(sh, split.n_points > 0, meas.has),
        centroid=jnp.where(s3, split.centroid, meas.centroid),
        n_points=jnp.where(sh, split.n_points, meas.n_points),
        volume=jnp.where(sh, state.volume, meas.volume),
        bbox_min=jnp.where(s3, split.bbox_min, meas.bbox_min),
        bbox_max=jnp.where(s3, split.bbox_max, meas.bbox_max),
        camera_points=jnp.where(s3, cam, meas.camera_points),
        cluster=jnp.where(sh, jnp.where(split.n_points > 0, share, -1), meas.cluster),
        # the part of a split cluster carries no edge or spread of its own: measured by its
        # centroid, and the track's remembered spread is kept
        edge_points=jnp.where(sh, 0.0, meas.edge_points),
        edge_centroid=meas.edge_centroid,
        covariance=jnp.where(sh[:, None, None], 0.0, meas.covariance),
        shape_cov=jnp.where(sh[:, None, None], 0.0, meas.shape_cov),
        shape_m3=jnp.where(s3, 0.0, meas.shape_m3),
        shape_m4=jnp.where(sh, 0.0, meas.shape_m4),
    )


def with_fragments(meas: Measurement, owner, clusters: ClusterTable) -> Measurement:
    """Fold fragment clusters (``owner`` (K,) track slot or -1) into their track's measurement."""
    m = meas.has.shape[0]
    one = (owner[:, None] == jnp.arange(m, dtype=jnp.int32)[None, :]) & clusters.valid[:, None]   # (K,M)
    w = one.astype(jnp.float32)
    nk = clusters.n_points.astype(jnp.float32)
    en, ec = _edges(clusters, meas.edge_points.dtype)
    # every per-track sum over its fragments in one product (one library call on a CPU
    # instead of one per field); point counts per camera are exact in float32 below 2^24
    cols = [nk[:, None], nk[:, None] * clusters.centroid, en[:, None], en[:, None] * ec, clusters.volume[:, None],
            clusters.camera_points.astype(jnp.float32)]
    sums = w.T @ jnp.concatenate(cols, axis=1)
    n_f, sum_f, e_f, esum_f, vol_f, cam_f = jnp.split(sums, list(itertools.accumulate(c.shape[1] for c in cols[:-1])), axis=1)
    n_f, e_f, vol_f = n_f[:, 0], e_f[:, 0], vol_f[:, 0]
    n_b = jnp.where(meas.has, meas.n_points, 0).astype(jnp.float32)
    n = n_b + n_f
    any_f = n_f > 0
    f3 = any_f[:, None]
    cen = (n_b[:, None] * meas.centroid + sum_f) / jnp.maximum(n, 1.0)[:, None]
    fmin = jnp.min(jnp.where(one[:, :, None], clusters.bbox_min[:, None, :], jnp.inf), axis=0)
    fmax = jnp.max(jnp.where(one[:, :, None], clusters.bbox_max[:, None, :], -jnp.inf), axis=0)
    # the union's spread about its centroid: each part's own plus its offset (parallel axes);
    # unknown (0) where a part's is (the part of a split cluster, a table without covariances)
    d_b = meas.centroid - cen
    d_k = clusters.centroid - cen[jnp.clip(owner, 0, m - 1)]
    part = nk[:, None, None] * (_covariances(clusters, cen.dtype) + d_k[:, :, None] * d_k[:, None, :])
    cov = (n_b[:, None, None] * (meas.covariance + d_b[:, :, None] * d_b[:, None, :])
           + jnp.einsum("km,kij->mij", w, part)) / jnp.maximum(n, 1.0)[:, None, None]
    known = (~meas.has | spread_known(meas.covariance)) & (clusters.covariance is not None)
    cov = jnp.where(known[:, None, None], cov, 0.0)
    return Measurement(
        has=meas.has,
        centroid=jnp.where(f3, cen, meas.centroid),
        n_points=(meas.n_points + n_f.astype(jnp.int32)).astype(jnp.int32),
        volume=meas.volume + vol_f,
        bbox_min=jnp.where(f3, jnp.minimum(meas.bbox_min, fmin), meas.bbox_min),
        bbox_max=jnp.where(f3, jnp.maximum(meas.bbox_max, fmax), meas.bbox_max),
        camera_points=meas.camera_points + jnp.round(cam_f).astype(jnp.int32),
        cluster=meas.cluster,
        edge_points=meas.edge_points + e_f,
        edge_centroid=(meas.edge_points[:, None] * meas.edge_centroid + esum_f)
        / jnp.maximum(meas.edge_points + e_f, 1.0)[:, None],
        covariance=jnp.where(f3[:, :, None], cov, meas.covariance),
        # a fragment is another piece of the object: no sphere is fitted to the union
        shape_cov=jnp.where(f3[:, :, None], 0.0, meas.shape_cov),
        shape_m3=jnp.where(f3, 0.0, meas.shape_m3),
        shape_m4=jnp.where(any_f, 0.0, meas.shape_m4),
    )


def box_offsets(meas: Measurement):
    """(M,3), (M,3): each measurement's box about its centroid, ``bbox_min - centroid <= 0``
    and ``bbox_max - centroid >= 0``."""
    return (jnp.minimum(meas.bbox_min - meas.centroid, 0.0), jnp.maximum(meas.bbox_max - meas.centroid, 0.0))


def cut_direction(meas: Measurement) -> Float[Array, "M 3"]:
    """(M, 3) the unit direction from each measurement's centroid to its cut points
    (``edge_centroid - centroid``: where the view is cut off); 0 without cut points or with
    them on the centroid (gradient-safe there). The one direction :func:`cut_anchored` and
    :func:`cut_noise` read."""
    d = meas.edge_centroid - meas.centroid
    d2 = jnp.sum(d * d, axis=-1, keepdims=True)
    cut = (meas.edge_points[:, None] > 0) & (d2 > 1e-12)
    return jnp.where(cut, d, 0.0) * jax.lax.rsqrt(jnp.where(cut, d2, 1.0))


#: a uniform slab of half-width h has standard deviation h / sqrt(3) across it
SLAB = math.sqrt(3.0)


def _along(n: Float[Array, "M 3"], cov: Float[Array, "M 3 3"]) -> Float[Array, "M"]:
    """(M,) the variance ``n^T cov n`` of each covariance along its unit direction."""
    return jnp.sum(n * sum(cov[:, :, j] * n[:, None, j] for j in range(3)), axis=-1)


def _reach(var: Float[Array, "M"]) -> Float[Array, "M"]:
    """(M,) ``sqrt(3 var)``: the half-extent of a uniform slab with variance ``var`` (0 for
    0, with finite gradients there)."""
    return jnp.float32(SLAB) * jnp.sqrt(jnp.maximum(var, 1e-12)) * (var > 0)


def cut_anchored(meas: Measurement, spread: Float[Array, "M 3 3"], gain, half: Float[Array, "M 3"] | None = None
                 ) -> tuple[Float[Array, "M 3"], Float[Array, "M"]]:
    """The position measured from a view cut off on one side, and the object's remembered
    half-extent ``h`` (M,) along the cut (what :func:`cut_noise` scales; where no spread is
    known, the remembered box's half-extents ``half`` (M,3) along the cut, if given).

    An object leaving a camera's field of view, entering it, or partly hidden by the arm
    shows only part of itself: its visible centroid lags behind (leaving) or runs ahead
    (entering) of the object, and a constant-velocity filter reads that drift as velocity.
    The perception marks the points where the view is cut off (``edge_points``: the image
    border, or a nearer surface in front); their mean (``edge_centroid``) lies on the cut,
    at the distance ``a = (edge_centroid - centroid) . n`` from the centroid along the unit
    direction ``n`` to it (:func:`cut_direction`). Seen whole, the object reaches
    ``h = sqrt(3) s`` from its centroid along ``n``, ``s`` its remembered spread there
    (``spread``: the covariance of its last view not cut off, or the current view's spread
    along ``n`` where that is larger): exact for an object of uniform extent along ``n``
    (a box, a board: standard deviation ``h / sqrt(3)``). Such an object's view keeps
    ``[-h, ..]`` up to the cut, its centroid ``a`` short of the cut, so the object's centroid
    lies ``h - a`` beyond the view's along ``n``.

    The cut points alone cannot tell a cut that hides the rest of the object from one that
    another camera sees past (the merged cloud of a rig: one camera's border runs across an
    object another camera sees whole), or from a thin occluder across the middle. The view's
    own spread can: a view as wide along ``n`` as the remembered object lacks nothing, and
    for a slab the view's narrowing ``h - sqrt(3) s_view`` is the shortfall itself. So the
    shortfall is the smaller of the two slab estimates, ``b = max(h - max(a, sqrt(3)
    s_view), 0)``. (Both are exact for a slab; a sliver of a round object is narrower than a
    slab's of the same depth, so its narrowing underestimates its shortfall and slivers of
    round objects stay partly corrected.)

    The measurement is ``centroid + gain * b * n``: the centroid for a view with no cut
    points, a cut beyond the object's reach, a view no narrower than the object or ``gain``
    0 (the paper); about the whole half-extent beyond a sliver. Only sums over points enter
    (centroids and spreads), never a single extreme point: a view's box is as noisy as its
    noisiest point. Across ``n`` the centroid stays (exactly so for an object symmetric
    about the cut's direction).
    """
    dtype = meas.centroid.dtype
    n = cut_direction(meas)
    view = jnp.maximum(_along(n, meas.covariance), 0.0)
    h = _reach(jnp.maximum(_along(n, spread.astype(dtype)), view))
    a = jnp.sum(n * (meas.edge_centroid - meas.centroid), axis=-1)
    b = jnp.maximum(h - jnp.maximum(a, _reach(view)), 0.0)
    g = jnp.clip(jnp.asarray(gain, dtype), 0.0, 1.0)
    if half is not None:
        h = jnp.where(h > 0, h, jnp.sum(jnp.abs(n) * half, axis=-1))
    return meas.centroid + (g * b)[:, None] * n, h


def cut_noise(meas: Measurement, half: Float[Array, "M"], gain) -> Float[Array, "M 3"]:
    """(M, 3) the measurement noise along the cut of a view cut off on one side, as the
    vector ``u`` of a rank-one covariance ``u u^T`` (``kalman.update``'s ``r_cut``).

    How far the object reaches beyond its cut the view does not show; :func:`cut_anchored`
    estimates it for an object of uniform extent, and the merged views of several cameras
    move a cut view's centroid along the cut as their shares change. Across the cut the
    centroid stays where a full view would put it. So ``u = gain * h * n``: ``n`` the unit
    direction from the centroid to its cut points, ``h`` (``half``) the object's remembered
    half-extent along ``n`` (:func:`cut_anchored`'s second result). The filter then trusts
    the measurement little along ``n`` and as before across it (exactly so when ``n`` is an
    eigenvector of the rest of the innovation covariance). Zero for a view with no cut
    points, cut points on the centroid, or ``gain`` 0 (the paper).
    """
    n = cut_direction(meas)
    return (jnp.asarray(gain, meas.centroid.dtype) * half)[:, None] * n


@pytree_dataclass
class SphereView:
    """Each track's sphere measurement this frame (:func:`sphere_view`).

    Attributes:
      centre (M,) bool: the track's position is its object's centre (a round object); use
        (M,) bool: measured by its fitted centre, with covariance ``cov`` (M,3,3); z (M,3):
        each track's measurement (the fitted centre, ``z_view`` moved by ``offset`` for
        the other views of a round object, else ``z_view``); round_views (M,)
        int32, radius (M,), offset (M,3): the track's new ``TrackerState`` fields; extra
        (M,3): the noise added to the other measurement of a round object (``offset^2``).
    """

    centre: Bool[Array, "M"]
    use: Bool[Array, "M"]
    z: Float[Array, "M 3"]
    cov: Float[Array, "M 3 3"]
    round_views: Int[Array, "M"]
    radius: Float[Array, "M"]
    offset: Float[Array, "M 3"]
    extra: Float[Array, "M 3"]


def sphere_view(meas: Measurement, state: TrackerState, predicted, z_view: Float[Array, "M 3"], measured,
                round_fit, n_ref) -> SphereView:
    """Whether and where each measured track is measured as a sphere (:mod:`jaxtrack.sphere`).

    ``predicted`` (M,3) the predicted positions; ``z_view`` the measurement otherwise used
    (the centroid, or measured beyond a cut); ``round_fit`` the roundness threshold; ``n_ref``
    (M,) the object's remembered largest visible point count.

    A whole view (no cut points) with shape moments votes: round (:func:`sphere.is_round`
    with ``round_fit`` and :func:`sphere.round_silhouette`) counts ``round_views`` up and
    enters the running mean of ``radius`` over the last :data:`sphere.RADIUS_VIEWS` round
    views; not round resets both. Cut views and views without moments leave them. A track
    whose last :data:`sphere.ROUND_VIEWS` whole views were round is kept at its object's
    centre (``centre``): it is entered on a round whole view and left at the first whole
    view that is not round. Every view of such a track with moments is fitted by the sphere
    of its radius (:func:`sphere.fit_known`), started from the view's own free fit for a
    whole view (so a jump of the velocity is followed, not refused as far from the
    prediction) and from the prediction for a cut view, and measured by that centre when
    the view holds at least :data:`sphere.SLIVER` of ``n_ref`` and the fit is finite and
    stays within one radius of its start. Otherwise -- a sliver too small to fit (under a
    tenth of a 16 cm ball's view through 1 % noise its fitted centre erred by 2-4 cm, far
    beyond what the linearised covariance says), the part of a split cluster, fragments
    folded in -- it is measured by ``z_view`` plus the offset from it to the centre remembered from
    its last fitted view (``offset``), whose error is unknown but as large as the offset
    itself when the view has changed since: ``extra`` (M,3), ``offset^2`` per axis, is
    added to that measurement's noise, and it is never re-anchored to.
    """
    xp = predicted
    dtype = meas.centroid.dtype
    known = measured & spread_known(meas.shape_cov) & spread_known(meas.covariance)
    cov, m3, m4 = (jax.lax.stop_gradient(a) for a in (meas.shape_cov, meas.shape_m3, meas.shape_m4))
    c_free, r_free, mis = sphere.fit(cov, m3, m4)
    whole = known & (meas.edge_points <= 0)
    vote = sphere.is_round(cov, c_free, r_free, mis, jnp.asarray(round_fit, dtype)) & sphere.round_silhouette(cov)
    views = jnp.where(whole, jnp.where(vote, state.round_views + 1, 0), state.round_views).astype(jnp.int32)
    w = 1.0 / jnp.minimum(jnp.maximum(views, 1), sphere.RADIUS_VIEWS).astype(dtype)
    radius = jnp.where(whole & vote, state.radius + w * (r_free - state.radius), jnp.where(whole, 0.0, state.radius))
    rounded = (views >= sphere.ROUND_VIEWS) & (radius > 0)
    enter = ~state.sphered & whole & vote
    centre = jnp.where(measured, rounded & (state.sphered | enter), state.sphered)
    # a whole view starts from its own free fit (it follows the object through a jump of
    # its velocity), a cut one from the prediction (its free fit is poorly conditioned)
    start = jnp.where(whole[:, None], c_free, xp - meas.centroid)
    r_use = jnp.where(centre, radius, 1.0)
    seen = jax.lax.stop_gradient(meas.covariance)
    # the fitted centre does not depend on where the iterations start: no gradient through them
    start = jax.lax.stop_gradient(start)
    c = sphere.fit_known(seen, cov, m3, r_use, jnp.where(centre[:, None], start, 0.0))
    finite = jnp.all(jnp.isfinite(c), axis=-1)
    c = jnp.where(finite[:, None], c, start)
    r_cov = sphere.noise(seen, cov, m3, m4, c, r_use, meas.n_points)
    big = meas.n_points.astype(dtype) >= jnp.float32(sphere.SLIVER) * n_ref
    use = centre & known & big & finite & (jnp.linalg.norm(c - start, axis=-1) <= radius)
    z = jnp.where(use[:, None], meas.centroid + c, jnp.where(centre[:, None], z_view + state.offset, z_view))
    offset = jnp.where(use[:, None], z - z_view, jnp.where(centre[:, None], state.offset, 0.0))
    eye = jnp.eye(3, dtype=dtype)
    extra = jnp.where((centre & ~use)[:, None], state.offset * state.offset, 0.0)
    return SphereView(centre=centre, use=use, z=z, cov=jnp.where(use[:, None, None], r_cov, eye),
                      round_views=views, radius=radius, offset=offset, extra=extra)
