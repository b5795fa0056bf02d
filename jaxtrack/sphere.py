"""Round objects measured by their centre: a sphere fitted to a cluster's shape moments.

A depth camera sees the side of an object that faces it. The centroid of those points lies
in front of the object's centre, by about half the radius for a ball, and it moves whenever
the view changes: another camera takes over, the image border or the arm cuts part of the
object off. A constant-velocity filter reads each such shift as velocity. A sphere's centre
does not move with the view: any patch of its surface, a whole cap or a sliver at the
border, lies at the same distance from the same point. So a track whose object is round is
measured by the centre of a sphere fitted to its points.

Everything here reads only the cluster table's *shape moments* (``ClusterTable.shape_cov``,
``shape_m3``, ``shape_m4``): the central moments ``C = E[d d^T]``, ``m3 = E[d |d|^2]`` and
``m4 = E[|d|^4]`` of the points ``d`` about their centroid, with the depth noise's expected
share removed (:func:`jaxtrack.cluster._covariance`). A sphere of centre ``c`` (relative to
the centroid) and radius ``r`` leaves the algebraic residual ``e = |d - c|^2 - r^2`` at each
point, and its mean square is a function of those moments alone:

    E[e^2] = m4 - 4 c . m3 + 4 c^T C c + 2 k tr C + k^2,   k = |c|^2 - r^2.

* :func:`fit` -- the free fit: minimising ``E[e^2]`` over ``c`` and ``r`` is linear, ``c =
  C^-1 m3 / 2`` and ``r^2 = tr C + |c|^2`` (the algebraic, "Kasa" fit). On the raw moments
  it is biased: noise along the rays fits a smaller sphere whose centre sits towards the
  camera (8 % small for a 16 cm ball through 1 % depth noise at 1.2 m). On the noise-free
  moments it is the adjusted least-squares estimator, consistent as the points grow:
  tested against simulated caps, it recovers the radius and centre without bias.
* :func:`fit_known` -- the centre of a sphere of known radius (the track's remembered one),
  by Gauss-Newton on ``E[e^2]`` from the track's predicted centre. With the radius known,
  a sliver of the surface at the image border fixes the centre nearly as well as a whole
  cap does; the free fit of a sliver is poorly conditioned.
* :func:`noise` -- the covariance of that centre: ``E[e^2] / (4 n) (C + c c^T)^-1`` (the
  Gauss-Newton covariance, ``J^T J = 4 n (C + c c^T)``, here with the covariance as seen),
  with the depth noise's share of ``E[e^2]`` put back (``4 tr(N (C + c c^T))``, ``N`` the
  noise covariance). It is small
  across a sliver's thin direction only where the known radius pins it, large where the
  sliver leaves the centre free: the filter weighs each view by what it shows.
* :func:`is_round` -- a whole view (not cut off, its own moments) is taken for a sphere when
  the fit leaves little residual (``misfit``: the rms radial deviation over the radius, at
  most ``FilterParams.round_fit``), the view spans enough of its sphere (``tr C >= r^2 / 4``;
  a whole cap seen from 3 radii or farther spans ``~r^2 / 2``; a board or a wall fits a
  large sphere nearly as well as a ball, its view narrow for the radius it fits) and its
  silhouette is round (:func:`round_silhouette`).

How a track uses these (:func:`jaxtrack.measure.sphere_view`): whole views that are round
count up its ``round_views`` and average its ``radius``; from ``ROUND_VIEWS`` in a row its
position is its object's centre, and every view with shape moments -- cut off or not -- is
measured by :func:`fit_known`, started from the view's own free fit (whole) or from the
prediction (cut), with :func:`noise` as its covariance instead of ``r_diag`` and the
partial-view terms. A sliver (under :data:`SLIVER` of the remembered points), a view without
moments (the part of a split cluster, fragments folded in) or a fit that lands farther than
one radius from its start is measured by the usual measurement plus the offset from it to
the centre remembered from the last fitted view, that offset squared added to its noise;
the switch between centroid and centre re-anchors the position without touching the
velocity. Limits: a concave surface seen from inside (a bowl) fits a
sphere as well as a ball and would be measured on the wrong side; a cylinder seen from its
side is not round and keeps the centroid.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .kalman import _inv3
from .kalman import _mv as _mv

__all__ = ["ROUND_VIEWS", "RADIUS_VIEWS", "SLIVER", "eigenvalues", "fit", "fit_known", "is_round", "misfit", "noise", "residual",
           "round_silhouette"]

#: whole round views in a row after which a track's object is measured as a sphere
ROUND_VIEWS = 3
#: the remembered radius is the running mean of the round whole views, up to this many
#: (then an exponential average with this weight)
RADIUS_VIEWS = 20
#: a whole view of a sphere has a round silhouette from any side: its points' spread across
#: the view (the two largest eigenvalues of ``C``) is the same both ways (0.95-1.0 measured
#: on simulated balls at 1-2 m); a board's or a limb's is not (0.03 for a 40 x 6 cm plank)
SILHOUETTE = 0.7
#: a view with fewer points than this share of the object's remembered largest view is a
#: sliver: its fitted centre is not used (:func:`jaxtrack.measure.sphere_view`)
SLIVER = 0.1
#: m^2 added to every fitted centre's covariance: a floor (1 mm) for what the covariance of
#: independent points leaves out -- a surface that is round only to within ``round_fit``,
#: depth errors that neighbouring pixels share -- and never a singular R (a perfect sphere
#: seen without noise)
FLOOR = 1e-6
#: Gauss-Newton steps of :func:`fit_known` (from a prediction within a radius it converges
#: to float32 precision in three; tested against a float64 least-squares solver)
ITERATIONS = 4
#: m^2 added to the normal matrix ``C + c c^T`` before it is inverted: a line of points leaves
#: the centre free along it (its noise then reaches ~``E[e^2] / (4 n EPS)``), never NaN
EPS = 1e-6


def _inv(A: Float[Array, "K 3 3"]) -> Float[Array, "K 3 3"]:
    """Closed-form inverses of K 3x3 matrices (:func:`jaxtrack.kalman._inv3`, adjugate over
    determinant): elementwise arithmetic instead of ``jnp.linalg``'s K small LAPACK calls
    one after the other on a CPU. Every matrix inverted here carries a positive ridge
    (``EPS`` or a share of its trace), so the determinant is never 0."""
    inv, _ = _inv3([[A[:, i, j] for j in range(3)] for i in range(3)])
    return jnp.stack([jnp.stack(row, -1) for row in inv], -2)


def eigenvalues(A: Float[Array, "K 3 3"]) -> Float[Array, "K 3"]:
    """(K, 3) the eigenvalues of K symmetric 3x3 matrices, ascending, in closed form (the
    trigonometric solution of the characteristic cubic; a multiple of the identity gives its
    one value thrice)."""
    a = A
    q = jnp.trace(a, axis1=-2, axis2=-1) / 3.0
    p1 = a[:, 0, 1] ** 2 + a[:, 0, 2] ** 2 + a[:, 1, 2] ** 2
    p2 = (a[:, 0, 0] - q) ** 2 + (a[:, 1, 1] - q) ** 2 + (a[:, 2, 2] - q) ** 2 + 2.0 * p1
    p = jnp.sqrt(jnp.maximum(p2, 0.0) / 6.0)
    ps = jnp.where(p > 0, p, 1.0)
    b = (a - q[:, None, None] * jnp.eye(3, dtype=a.dtype)) / ps[:, None, None]
    det = (b[:, 0, 0] * (b[:, 1, 1] * b[:, 2, 2] - b[:, 1, 2] * b[:, 2, 1])
           - b[:, 0, 1] * (b[:, 1, 0] * b[:, 2, 2] - b[:, 1, 2] * b[:, 2, 0])
           + b[:, 0, 2] * (b[:, 1, 0] * b[:, 2, 1] - b[:, 1, 1] * b[:, 2, 0]))
    r = jnp.clip(0.5 * det, -1.0, 1.0)
    phi = jnp.arccos(r) / 3.0
    hi = q + 2.0 * p * jnp.cos(phi)
    lo = q + 2.0 * p * jnp.cos(phi + 2.0 * jnp.pi / 3.0)
    return jnp.stack([lo, 3.0 * q - hi - lo, hi], axis=-1)


def _normal(cov: Float[Array, "K 3 3"], c: Float[Array, "K 3"]) -> Float[Array, "K 3 3"]:
    """``C + c c^T + EPS I``: the Gauss-Newton normal matrix (over ``4 n``)."""
    return cov + c[:, :, None] * c[:, None, :] + jnp.float32(EPS) * jnp.eye(3, dtype=cov.dtype)


def residual(cov, m3, m4, c, radius) -> Float[Array, "K"]:
    """(K,) the mean squared algebraic residual ``E[(|d - c|^2 - r^2)^2]`` of the sphere
    (offset ``c`` (K,3) from the centroid, ``radius`` (K,)) from the moments (module
    docstring); may come out slightly negative on noise-free moments of a perfect sphere."""
    k = jnp.sum(c * c, axis=-1) - radius * radius
    tr = jnp.trace(cov, axis1=-2, axis2=-1)
    return (m4 - 4.0 * jnp.sum(c * m3, axis=-1) + 4.0 * jnp.sum(c * _mv(cov, c), axis=-1) + 2.0 * k * tr + k * k)


def misfit(cov, m3, m4, c, radius) -> Float[Array, "K"]:
    """(K,) the rms radial deviation of the points from the sphere over its radius,
    ``sqrt(E[e^2]) / (2 r^2)`` (``e ~ 2 r delta`` for a radial deviation ``delta``)."""
    r2 = jnp.maximum(radius * radius, 1e-12)
    return jnp.sqrt(jnp.maximum(residual(cov, m3, m4, c, radius), 0.0)) / (2.0 * r2)


def fit(cov: Float[Array, "K 3 3"], m3: Float[Array, "K 3"], m4: Float[Array, "K"]
        ) -> tuple[Float[Array, "K 3"], Float[Array, "K"], Float[Array, "K"]]:
    """The free sphere fit of each cluster's shape moments: ``(offset c (K,3) of the centre
    from the centroid, radius (K,), misfit (K,))`` (module docstring). Zero moments (an
    empty slot) give zeros."""
    tr = jnp.trace(cov, axis1=-2, axis2=-1)
    # a millionth of the spread (never a bias worth a micrometre) keeps a degenerate view finite
    a = cov + (1e-6 * jnp.abs(tr) + 1e-12)[:, None, None] * jnp.eye(3, dtype=cov.dtype)
    c = 0.5 * _mv(_inv(a), m3)
    r = jnp.sqrt(jnp.maximum(jnp.trace(cov, axis1=-2, axis2=-1) + jnp.sum(c * c, axis=-1), 0.0))
    return c, r, misfit(cov, m3, m4, c, r)


def fit_known(seen: Float[Array, "K 3 3"], cov: Float[Array, "K 3 3"], m3: Float[Array, "K 3"],
              radius: Float[Array, "K"], c0: Float[Array, "K 3"]) -> Float[Array, "K 3"]:
    """(K,3) the offset from the centroid of the centre of the sphere of radius ``radius``
    that best fits the moments, by :data:`ITERATIONS` Gauss-Newton steps on ``E[e^2]``
    from ``c0`` (the predicted centre less the centroid). The step solves ``2 (C' + c c^T)
    delta = g`` with ``g = m3 - 2 C c - c (tr C + |c|^2 - r^2)`` (the gradient of ``E[e^2]``
    is ``-4 g``). The gradient reads the noise-free moments; the normal matrix the
    covariance as seen, ``C' = seen`` (positive semi-definite: the noise-free one of a
    sliver a few points thick can come out indefinite), which changes the path, not the
    minimum."""
    tr = jnp.trace(cov, axis1=-2, axis2=-1)
    r2 = radius * radius

    def step(c, _):
        g = m3 - 2.0 * _mv(cov, c) - c * (tr + jnp.sum(c * c, axis=-1) - r2)[:, None]
        return c + 0.5 * _mv(_inv(_normal(seen, c)), g), None

    # unrolled: the steps fuse with one another instead of running as a loop of small kernels
    return jax.lax.scan(step, c0, None, length=ITERATIONS, unroll=True)[0]


def noise(seen: Float[Array, "K 3 3"], cov, m3, m4, c, radius, n_points) -> Float[Array, "K 3 3"]:
    """(K,3,3) the covariance of a fitted centre (module docstring): ``seen`` the points'
    covariance as seen (``ClusterTable.covariance``; less ``cov``, the noise's), ``c`` and
    ``radius`` the fit, ``n_points`` (K,) the points it was fitted to. The normal matrix is
    ``seen + c c^T`` (positive definite, see :func:`fit_known`), and the mean squared
    residual counts the three fitted coordinates (``n / (n - 3)``): a sliver of ten points
    leaves its centre free where its points are only noise thick."""
    a = _normal(seen, c)
    n_cov = seen - cov
    n = jnp.maximum(n_points.astype(cov.dtype), 4.0)
    e2 = (jnp.maximum(residual(cov, m3, m4, c, radius), 0.0) + 4.0 * jnp.maximum(
        jnp.sum(n_cov * jnp.swapaxes(a, -1, -2), axis=(-2, -1)), 0.0)) * n / (n - 3.0)
    scale = e2 / (4.0 * n)
    inv = _inv(a)
    eye = jnp.eye(3, dtype=cov.dtype)
    return scale[:, None, None] * 0.5 * (inv + jnp.swapaxes(inv, -1, -2)) + jnp.float32(FLOOR) * eye


def is_round(cov, c, radius, fit_misfit, max_misfit) -> Bool[Array, "K"]:
    """(K,) the free fit takes the view for a sphere: finite, positive radius, ``misfit <=
    max_misfit`` and a view spanning enough of its sphere, ``tr C >= r^2 / 4`` (module
    docstring; the silhouette is :func:`round_silhouette`'s). ``max_misfit`` 0 never does
    (the paper: centroids only)."""
    tr = jnp.trace(cov, axis1=-2, axis2=-1)
    ok = jnp.all(jnp.isfinite(c), axis=-1) & jnp.isfinite(radius) & (radius > 0) & jnp.isfinite(fit_misfit)
    return ok & (fit_misfit <= max_misfit) & (4.0 * tr >= radius * radius) & (max_misfit > 0)


def round_silhouette(cov: Float[Array, "K 3 3"]) -> Bool[Array, "K"]:
    """(K,) the view's spread is as wide one way across as the other: the second largest
    eigenvalue of ``C`` at least :data:`SILHOUETTE` times the largest (a sphere's silhouette is
    a disc from every side)."""
    ev = eigenvalues(jax.lax.stop_gradient(cov))
    return ev[:, 1] >= jnp.float32(SILHOUETTE) * jnp.maximum(ev[:, 2], 1e-12)
