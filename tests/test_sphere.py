"""Round objects measured by their centre (jaxtrack.sphere, the cluster table's shape moments,
measure.sphere_view, the tracker): each against a float64 oracle written from the points.

Oracles: numpy's moments of the points themselves; scipy's least-squares solver on the
per-point residuals ``|p - c|^2 - r^2``; the Gauss-Newton covariance written from the
per-point Jacobian; simulated caps of known spheres seen through known depth noise.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import least_squares

from jaxtrack import cluster, kalman, sphere, tracks
from jaxtrack.config import load_config
from jaxtrack.types import Config
from test_associate import clusters_of

# float32 moments of ~500 points a few cm across: the fitted centre and radius to 0.1 mm
FIT_TOL = 1e-4


def _cap(rng, centre, radius, n=500, rel=0.0, max_angle=70.0, keep=None):
    """Points of the side of a sphere a pinhole camera at the origin sees (up to
    ``max_angle`` off face-on, as a mixed-pixel filter keeps), with depth noise ``rel`` times
    the depth along each ray; ``keep`` an optional mask on the n clean points (a cut view:
    fewer points). Returns (points (<= n,3), their noise vectors rel * p)."""
    centre = np.asarray(centre, np.float64)
    pts = []
    while sum(len(p) for p in pts) < n:
        u = rng.uniform(-0.25, 0.25, (20000, 2))
        d = np.c_[u, np.ones(len(u))]
        d /= np.linalg.norm(d, axis=1)[:, None]
        b = d @ centre
        disc = b * b - (centre @ centre - radius * radius)
        hit = disc > 0
        p = d[hit] * (b[hit] - np.sqrt(disc[hit]))[:, None]
        face = -np.sum((p - centre) / radius * d[hit], axis=1)
        pts.append(p[face > np.cos(np.radians(max_angle))])
    p = np.concatenate(pts)[:n]
    if keep is not None:
        p = p[keep(p)]
    w = rel * p
    return p + rng.standard_normal(len(p))[:, None] * w, w


def _moments(p, w=None):
    """float64 oracle of the table's moments from the points: (centroid, seen covariance,
    noise-free covariance, m3, m4), the noise terms of ``cluster._covariance`` written out."""
    c = p.mean(0)
    d = p - c
    z = np.sum(d * d, axis=1)
    seen = d.T @ d / len(p)
    m3, m4 = (d * z[:, None]).mean(0), (z * z).mean()
    if w is None:
        return c, seen, seen, m3, m4
    s, q = np.sum(w * w, axis=1), np.sum(w * d, axis=1)
    cov = seen - w.T @ w / len(p)
    m3 = m3 - (d * s[:, None] + 2.0 * w * q[:, None]).mean(0)
    m4 = m4 - (4.0 * q * q + 2.0 * z * s - 3.0 * s * s).mean()
    return c, seen, cov, m3, m4


def _config():
    return Config(voxel_size=0.05, grid_origin=(-1.0, -1.0, 0.0), grid_shape=(40, 40, 60), max_voxels=2048,
                  max_clusters=8, max_tracks=4)


def _table_moments(p, w):
    """The cluster table's moments of one cluster of points ``p`` (noise vectors ``w``), jitted."""
    n = 1024
    pts = np.zeros((n, 3), np.float32)
    ray = np.zeros((n, 3), np.float32)
    pts[:len(p)], ray[:len(p)] = p, w
    valid = np.arange(n) < len(p)
    fn = jax.jit(lambda a, v, r: cluster.cluster_points(a, v, 5, _config(), views=cluster.PointViews(ray_noise=r)).table)
    t = fn(pts, valid, ray)
    k = int(np.argmax(np.asarray(t.n_points)))
    assert int(t.n_points[k]) == len(p)
    return (np.asarray(t.centroid[k]), np.asarray(t.covariance[k]), np.asarray(t.shape_cov[k]),
            np.asarray(t.shape_m3[k]), np.asarray(t.shape_m4[k]))


def test_table_shape_moments_match_numpy():
    """``ClusterTable.shape_cov / shape_m3 / shape_m4`` (noise share removed) and
    ``covariance`` (as seen) against the float64 moments of the points, under jit:
    covariance to 1e-7 m^2, m3 to 1e-8 m^3, m4 to 1e-9 m^4 (float32 two-pass sums)."""
    rng = np.random.default_rng(0)
    p, w = _cap(rng, [0.1, -0.05, 1.2], 0.08, n=600, rel=0.01)
    got = _table_moments(p, w)
    want = _moments(p, w)
    for g, e, tol in zip(got, want, (1e-6, 1e-7, 1e-7, 1e-8, 1e-9)):
        np.testing.assert_allclose(g, e, atol=tol)


@pytest.mark.parametrize("rel", [0.005, 0.012])
def test_noise_free_moments_fit_the_true_sphere(rel):
    """Over 100 simulated caps of a 16 cm ball at 1.2 m through ``rel`` depth noise, the free
    fit of the noise-free moments is unbiased: mean radius within 1.5 % (its standard error
    is 0.5 % at 1.2 % noise), mean centre within 2 mm; the same fit of the moments as seen
    is not (radius > 3 % short at 1.2 % noise: what the errors-in-variables correction is
    for)."""
    rng = np.random.default_rng(1)
    centre, r = np.array([0.05, 0.02, 1.2]), 0.08
    fits, raw = [], []
    for _ in range(100):
        p, w = _cap(rng, centre, r, n=500, rel=rel)
        c, seen, cov, m3, m4 = _moments(p, w)
        co, ro, _ = sphere.fit(jnp.asarray(cov[None], jnp.float32), jnp.asarray(m3[None], jnp.float32),
                               jnp.asarray([m4], jnp.float32))
        fits.append(np.r_[c + np.asarray(co[0]), float(ro[0])])
        _, s3, s4 = _moments(p)[2:]
        cr, rr, _ = sphere.fit(jnp.asarray(seen[None], jnp.float32), jnp.asarray(s3[None], jnp.float32),
                               jnp.asarray([s4], jnp.float32))
        raw.append(float(rr[0]))
    fits = np.array(fits)
    assert abs(fits[:, 3].mean() - r) < 0.015 * r
    assert np.linalg.norm(fits[:, :3].mean(0) - centre) < 2e-3
    if rel > 0.01:
        assert np.mean(raw) < 0.97 * r


def test_free_fit_is_exact_on_a_clean_cap_and_zero_on_empty_slots():
    """A noise-free cap: the free fit's centre and radius to FIT_TOL, misfit below 1e-3;
    all-zero moments (an empty slot) give finite zeros."""
    rng = np.random.default_rng(2)
    centre, r = np.array([-0.1, 0.1, 1.0]), 0.07
    p, _ = _cap(rng, centre, r, n=400)
    c, seen, cov, m3, m4 = _moments(p)
    args = [jnp.asarray(a, jnp.float32) for a in (np.stack([cov, np.zeros((3, 3))]), np.stack([m3, np.zeros(3)]),
                                                    np.array([m4, 0.0]))]
    co, ro, mis = jax.jit(sphere.fit)(*args)
    np.testing.assert_allclose(c + np.asarray(co[0]), centre, atol=FIT_TOL)
    assert abs(float(ro[0]) - r) < FIT_TOL and float(mis[0]) < 1e-3
    assert np.all(np.isfinite(np.asarray(co))) and float(ro[1]) == 0.0


def _lsq_centre(p, r, c0):
    """scipy oracle: the centre minimising sum (|p - c|^2 - r^2)^2 (float64, from c0)."""
    return least_squares(lambda c: np.sum((p - c) ** 2, axis=1) - r * r, c0, xtol=1e-14, ftol=1e-14).x


@pytest.mark.parametrize("cut", [None, 0.04, 0.065])
def test_known_radius_fit_matches_least_squares(cut):
    """The known-radius centre of a whole cap, and of slivers beyond x > cut (a view the image
    border cuts off), against scipy's least squares on the points, from a start 1 cm off:
    to FIT_TOL (noise-free moments of clean points: the two minimise the same sum)."""
    rng = np.random.default_rng(3)
    centre, r = np.array([0.0, 0.0, 1.1]), 0.08
    keep = None if cut is None else (lambda q: q[:, 0] > cut)
    p, _ = _cap(rng, centre, r, n=2000, keep=keep)
    c, seen, cov, m3, _ = _moments(p)
    start = centre + np.array([0.01, -0.006, 0.004])
    want = _lsq_centre(p, r, start)
    f32 = lambda a: jnp.asarray(a[None], jnp.float32)  # noqa: E731
    got = jax.jit(sphere.fit_known)(f32(seen), f32(cov), f32(m3), jnp.asarray([r], jnp.float32), f32(start - c))
    np.testing.assert_allclose(c + np.asarray(got[0]), want, atol=FIT_TOL)
    np.testing.assert_allclose(want, centre, atol=FIT_TOL)


def test_fit_noise_matches_the_gauss_newton_covariance_of_the_points():
    """``sphere.noise`` against ``sigma^2 (J^T J)^-1`` written from the per-point Jacobian
    ``J_i = -2 (p_i - c)`` and residuals (float64, sigma^2 the mean squared residual with the
    three fitted coordinates counted) plus the module's floor, on a noisy cap whose moments
    are taken as seen: rtol 1e-3."""
    rng = np.random.default_rng(4)
    centre, r = np.array([0.02, 0.0, 1.0]), 0.08
    p, _ = _cap(rng, centre, r, n=1500, keep=lambda q: q[:, 0] > 0.03)
    p = p + 0.002 * rng.standard_normal(p.shape)
    c, seen, cov, m3, m4 = _moments(p)
    fit = _lsq_centre(p, r, centre)
    e = np.sum((p - fit) ** 2, axis=1) - r * r
    J = -2.0 * (p - fit)
    n = len(p)
    # the normal matrix as the module writes it: E[(p - c)(p - c)^T] about the centroid plus EPS
    JtJ = J.T @ J + 4.0 * n * sphere.EPS * np.eye(3)
    want = (e @ e / (n - 3)) * np.linalg.inv(JtJ) + sphere.FLOOR * np.eye(3)
    f32 = lambda a: jnp.asarray(a[None], jnp.float32)  # noqa: E731
    got = sphere.noise(f32(seen), f32(seen), f32(m3), jnp.asarray([m4], jnp.float32), f32(fit - c),
                       jnp.asarray([r], jnp.float32), jnp.asarray([n]))
    np.testing.assert_allclose(np.asarray(got[0]), want, rtol=1e-3, atol=1e-12)


def _box_faces(rng, lo, hi, n=600):
    """Points on the three faces of a box a camera below it sees (its bottom and two sides)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    out = []
    for axis, side in ((2, 0), (0, 0), (1, 0)):
        q = rng.uniform(lo, hi, (n // 3, 3))
        q[:, axis] = (lo, hi)[side][axis]
        out.append(q)
    return np.concatenate(out)


def test_round_views_are_told_from_boards_boxes_and_walls():
    """``is_round`` and ``round_silhouette`` (the free fit of the moments as seen, clean
    points): true for caps of balls from 3.5 to 20 cm radius; false for a 40 x 6 x 2 cm
    plank, a 20 x 12 x 10 cm box, a flat 1 m wall patch and a ``round_fit`` of 0."""
    rng = np.random.default_rng(5)
    views = [_cap(rng, [0.1, 0.0, d], r)[0] for r, d in ((0.035, 0.8), (0.08, 1.2), (0.2, 2.0))]
    views += [_box_faces(rng, [-0.2, -0.03, 1.0], [0.2, 0.03, 1.02]), _box_faces(rng, [0.0, 0.0, 1.0], [0.2, 0.12, 1.1]),
              np.c_[rng.uniform(-0.5, 0.5, (500, 2)), np.full(500, 2.0)]]
    mom = [_moments(v) for v in views]
    cov = jnp.asarray(np.stack([m[2] for m in mom]), jnp.float32)
    m3 = jnp.asarray(np.stack([m[3] for m in mom]), jnp.float32)
    m4 = jnp.asarray(np.array([m[4] for m in mom]), jnp.float32)
    c, r, mis = sphere.fit(cov, m3, m4)
    got = np.asarray(sphere.is_round(cov, c, r, mis, 0.1) & sphere.round_silhouette(cov))
    np.testing.assert_array_equal(got, [True, True, True, False, False, False])
    assert not np.any(np.asarray(sphere.is_round(cov, c, r, mis, 0.0)))


def test_own_noise_update_matches_the_textbook_update():
    """``kalman.Noise(own=..., own_cov=R)``: those slots are updated with R alone (the
    float64 textbook update with that R), the others with ``diag(r_diag) + extra``, under
    jit and vmap over two settings: KF_TOL 1e-5."""
    rng = np.random.default_rng(6)
    m = 6
    x = rng.normal(size=(m, 6)).astype(np.float32)
    a = rng.normal(size=(m, 6, 6))
    P = (a @ np.swapaxes(a, 1, 2) * 0.01 + np.eye(6) * 1e-3).astype(np.float32)
    z = rng.normal(size=(m, 3)).astype(np.float32)
    b = rng.normal(size=(m, 3, 3))
    R = (b @ np.swapaxes(b, 1, 2) * 1e-3 + np.eye(3) * 1e-5).astype(np.float32)
    own = np.array([True, False, True, False, True, True])
    extra = np.full((m, 3), 0.01, np.float32)
    base = kalman.FilterParams()
    fps = jax.tree_util.tree_map(lambda *v: jnp.stack(v), base, dataclasses.replace(base, r_diag=jnp.full(3, 0.3)))
    noise = kalman.Noise(extra=extra, own=own, own_cov=R)
    xs, Ps = jax.jit(jax.vmap(lambda fp: kalman.update(x, P, z, np.ones(m, bool), fp, noise=noise)))(fps)
    for k in range(2):
        rd = np.asarray(fps.r_diag[k], np.float64)
        for i in range(m):
            Ri = R[i].astype(np.float64) if own[i] else np.diag(rd + extra[i])
            H = np.hstack([np.eye(3), np.zeros((3, 3))])
            Pi = P[i].astype(np.float64)
            S = H @ Pi @ H.T + Ri
            K = Pi @ H.T @ np.linalg.inv(S)
            np.testing.assert_allclose(np.asarray(xs[k, i]), x[i] + K @ (z[i] - H @ x[i]), rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(np.asarray(Ps[k, i]), (np.eye(6) - K @ H) @ Pi, rtol=1e-5, atol=1e-5)


# ------------------------------------------------------------------ through the tracker

T_S = 1.0 / 45.0
BORDER = 0.05  # m: the image border of the scene below, a plane x = BORDER the view ends at
SPEED = 0.45  # m/s: the ball's, along +x


#: the shipped default (configs/default.yaml): its parameters and motion model
DEFAULT = load_config("default")


def _scene_config():
    return Config(num_cameras=0, max_points=2048, voxel_size=0.05, grid_origin=(-1.0, -1.0, 0.0),
                  grid_shape=(40, 40, 60), max_voxels=1024, max_clusters=8, max_tracks=4, gating="mahalanobis",
                  split_merges=True, motion=DEFAULT.config.motion)


_STEP: dict = {}


def _step(cfg):
    """jit((params, state, points, valid, edge, ray, stamp) -> (state, table)): the clustering
    (edge flags and ray noise given) and the track step."""
    if cfg not in _STEP:
        def one(params, s, pts, valid, edge, ray, t):
            res = cluster.cluster_points(pts, valid, params.perception.min_cluster_points, cfg,
                                         views=cluster.PointViews(edge=edge, ray_noise=ray))
            s, tab, _ = tracks.step(params, s, res.table, t, cfg, voxels=res.voxels)
            return s, tab
        _STEP[cfg] = jax.jit(one)
    return _STEP[cfg]


def _leaving_ball(rng, frames=60, v=SPEED, rel=0.01):
    """A 16 cm ball 1.2 m in front of a camera at the origin moves along +x at ``v`` m/s and
    leaves the view at the border x = BORDER: whole for ten frames, then cut ever shorter,
    the points within 1 cm of the border flagged as edge points. Returns per frame (stamp,
    points, edge, ray noise, true centre)."""
    out = []
    for i in range(frames):
        centre = np.array([-0.25 + v * i * T_S, 0.0, 1.2])
        p, w = _cap(rng, centre, 0.08, n=500, rel=rel, keep=lambda q: q[:, 0] < BORDER)
        edge = p[:, 0] > BORDER - 0.01
        if len(p) < 10:
            break
        out.append((i * T_S, p, edge, w, centre))
    return out


def _track_ball(params, frames):
    cfg = _scene_config()
    one = _step(cfg)
    s = tracks.empty_state(cfg)
    rows = []
    for t, p, edge, w, _ in frames:
        n = cfg.max_points
        pts, ray = np.zeros((n, 3), np.float32), np.zeros((n, 3), np.float32)
        e, valid = np.zeros(n, bool), np.arange(n) < len(p)
        pts[:len(p)], ray[:len(p)], e[:len(p)] = p, w, edge
        s, tab = one(params, s, pts, valid, e, ray, jnp.float32(t))
        k = int(np.argmax(np.asarray(tab.id) >= 0))
        rows.append((np.asarray(tab.position[k]), np.asarray(tab.velocity[k]), bool(s.sphered[k]), int(tab.id[k]),
                     int(edge.sum())))
    return rows


def test_a_round_object_leaving_the_view_is_measured_at_its_centre():
    """A ball leaving a camera's view (``_leaving_ball``) through the shipped default: after
    ``ROUND_VIEWS`` whole views its track is kept at the ball's centre; in every cut frame,
    down to the last one of 10-20 points, its position stays within 5 mm of the true centre
    and its velocity within 0.1 m/s of the truth, one id throughout. With ``round_fit`` 0
    (the paper's centroid) the same frames trail the centre by more than 3 cm along the cut
    and the velocity by more than 0.1 m/s."""
    rng = np.random.default_rng(7)
    frames = _leaving_ball(rng)
    params = DEFAULT.params
    rows = _track_ball(params, frames)
    assert len({r[3] for r in rows}) == 1
    assert all(r[2] for r in rows[sphere.ROUND_VIEWS + 1:])
    cut = [i for i, (_, _, e, _, _) in enumerate(frames) if e.any()]
    assert len(cut) >= 12 and len(frames[cut[-1]][1]) < 0.05 * 500
    for i in cut:
        pos, vel = rows[i][0], rows[i][1]
        assert np.linalg.norm(pos - frames[i][4]) < 5e-3, (i, pos - frames[i][4])
        assert np.linalg.norm(vel - [SPEED, 0.0, 0.0]) < 0.1, (i, vel)
    flat = _track_ball(params.replace(round_fit=0.0), frames)
    assert not any(r[2] for r in flat)
    assert max(abs(flat[i][0][0] - frames[i][4][0]) for i in cut) > 0.03
    assert max(np.linalg.norm(flat[i][1] - [SPEED, 0.0, 0.0]) for i in cut) > 0.1


def test_a_board_is_never_taken_for_a_sphere():
    """A 40 x 6 x 2 cm board seen from below (its three visible faces) moving along x: its
    track keeps the centroid (never ``sphered``) in every frame."""
    rng = np.random.default_rng(8)
    frames = []
    for i in range(12):
        lo = np.array([-0.3 + 0.01 * i, -0.03, 1.0])
        p = _box_faces(rng, lo, lo + [0.4, 0.06, 0.02])
        frames.append((i * T_S, p, np.zeros(len(p), bool), 0.01 * p, lo))
    rows = _track_ball(DEFAULT.params, frames)
    assert not any(r[2] for r in rows)


def _meas(views, edge):
    """A Measurement of one track per view (moments of the points, ``edge`` cut points)."""
    from jaxtrack import measure
    mom = [_moments(v) for v in views]
    f = lambda a: jnp.asarray(np.stack(a), jnp.float32)  # noqa: E731
    m = len(views)
    return measure.Measurement(
        has=jnp.ones(m, bool), centroid=f([x[0] for x in mom]), n_points=jnp.asarray([len(v) for v in views]),
        volume=jnp.zeros(m), bbox_min=f([v.min(0) for v in views]), bbox_max=f([v.max(0) for v in views]),
        camera_points=jnp.asarray([[len(v)] for v in views]), cluster=jnp.zeros(m, jnp.int32),
        edge_points=jnp.asarray(edge, jnp.float32), edge_centroid=f([x[0] for x in mom]),
        covariance=f([x[1] for x in mom]), shape_cov=f([x[2] for x in mom]), shape_m3=f([x[3] for x in mom]),
        shape_m4=jnp.asarray([x[4] for x in mom], jnp.float32))


def test_sphere_view_counts_round_views_and_keeps_the_centre():
    """``measure.sphere_view``'s rules, one track per case, against their statement: a round
    whole view counts up and enters the running radius mean (slot 0: 2 -> 3 views, enters
    the centre); a board's whole view resets count and radius (1); a cut view leaves them and
    a centred track is fitted from its prediction (2); a sliver (under ``SLIVER`` of n_ref)
    of a centred track is measured by the view plus its remembered offset, with the offset
    squared added to its noise (3); a round view short of ``ROUND_VIEWS`` does not enter (4)."""
    from jaxtrack import TrackerState, measure
    rng = np.random.default_rng(9)
    ctr = np.array([0.0, 0.0, 1.2])
    ball, _ = _cap(rng, ctr, 0.08, n=500)
    board = _box_faces(rng, [-0.2, -0.03, 1.0], [0.2, 0.03, 1.02])
    cut, _ = _cap(rng, ctr, 0.08, n=500, keep=lambda q: q[:, 0] > 0.0)
    sliver = cut[cut[:, 0] > 0.06][:20]
    meas = _meas([ball, board, cut, sliver, ball], [0, 0, 30, 10, 0])
    s = TrackerState.init(5)
    s = dataclasses.replace(s, round_views=jnp.asarray([2, 5, 5, 5, 1]), radius=jnp.asarray([0.0805, 0.08, 0.08, 0.08, 0.08]),
                            sphered=jnp.asarray([False, True, True, True, False]),
                            offset=jnp.asarray([[0, 0, 0], [0, 0, 0], [0, 0, 0], [0.01, 0.0, 0.05], [0, 0, 0]], jnp.float32))
    pred = jnp.asarray(np.tile(ctr + [0.002, 0.0, 0.0], (5, 1)), jnp.float32)
    z_view = meas.centroid
    n_ref = jnp.full(5, 500.0)
    sv = jax.jit(measure.sphere_view)(meas, s, pred, z_view, jnp.ones(5, bool), 0.1, n_ref)
    _, r_ball, _ = sphere.fit(meas.shape_cov[:1], meas.shape_m3[:1], meas.shape_m4[:1])
    np.testing.assert_array_equal(np.asarray(sv.round_views), [3, 0, 5, 5, 2])
    np.testing.assert_allclose(float(sv.radius[0]), 0.0805 + (float(r_ball[0]) - 0.0805) / 3, atol=1e-6)
    np.testing.assert_allclose(np.asarray(sv.radius[1:]), [0.0, 0.08, 0.08, 0.08 + (float(r_ball[0]) - 0.08) / 2],
                               atol=1e-6)
    np.testing.assert_array_equal(np.asarray(sv.centre), [True, False, True, True, False])
    np.testing.assert_array_equal(np.asarray(sv.use), [True, False, True, False, False])
    np.testing.assert_allclose(np.asarray(sv.z[0]), ctr, atol=1e-3)   # the radius is 0.2 mm off
    np.testing.assert_allclose(np.asarray(sv.z[2]), ctr, atol=5 * FIT_TOL)
    np.testing.assert_allclose(np.asarray(sv.z[3]), np.asarray(z_view[3]) + [0.01, 0.0, 0.05], atol=1e-6)
    np.testing.assert_allclose(np.asarray(sv.extra[3]), [1e-4, 0.0, 2.5e-3], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(sv.offset[3]), [0.01, 0.0, 0.05], atol=1e-7)
    assert not np.any(np.asarray(sv.extra)[[0, 1, 2, 4]])


def test_closed_form_eigenvalues_and_inverse_match_numpy():
    """``sphere.eigenvalues`` and the closed-form inverse against numpy (float64) on random
    covariances with spreads from 1 mm to 1 m, a multiple of the identity and a rank-one
    matrix: eigenvalues to 1e-5 of the largest, inverses to rtol 1e-4 (condition <= 1e4)."""
    rng = np.random.default_rng(10)
    a = rng.normal(size=(64, 3, 3)) * rng.uniform(1e-3, 1.0, (64, 1, 1))
    covs = np.einsum("kij,klj->kil", a, a) + 1e-6 * np.eye(3)
    covs = np.concatenate([covs, [np.eye(3) * 2e-3, np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]) * 1e-3]])
    got = np.asarray(jax.jit(sphere.eigenvalues)(jnp.asarray(covs, jnp.float32)))
    want = np.linalg.eigvalsh(covs)
    err = np.abs(got - want) / np.abs(want).max(axis=1, keepdims=True)
    assert err.max() < 1e-5, (err.max(), np.unravel_index(err.argmax(), err.shape))
    well = np.linalg.cond(covs) < 1e4
    inv = np.asarray(jax.jit(sphere._inv)(jnp.asarray(covs[well], jnp.float32)))
    np.testing.assert_allclose(inv, np.linalg.inv(covs[well]), rtol=1e-4, atol=1e-4 * np.abs(np.linalg.inv(covs[well])).max())


def test_gradients_through_a_sphere_measured_update_are_finite():
    """``jaxtrack fit`` differentiates the step in the filter's noise: through a frame whose
    track is measured by its sphere's centre (a cut view and a sliver) the gradients of the
    updated state in ``r_diag``, ``q_diag``, ``q_acc`` and ``imm_quiet`` are finite."""
    rng = np.random.default_rng(12)
    frames = _leaving_ball(rng)
    cfg = _scene_config()
    one = _step(cfg)
    s = tracks.empty_state(cfg)
    n = cfg.max_points

    def inputs(fr):
        t, p, edge, w, _ = fr
        pts, ray = np.zeros((n, 3), np.float32), np.zeros((n, 3), np.float32)
        e, valid = np.zeros(n, bool), np.arange(n) < len(p)
        pts[:len(p)], ray[:len(p)], e[:len(p)] = p, w, edge
        return pts, valid, e, ray, jnp.float32(t)

    def f(fp, s, table, t):
        params = dataclasses.replace(DEFAULT.params, filter=fp)
        s2, _, _ = tracks.step(params, s, table.table, t, cfg, voxels=table.voxels)
        return jnp.sum(s2.x) + jnp.sum(s2.P)

    grad = jax.jit(jax.grad(f))  # one compilation for both frames
    cut = [i for i, (_, _, e, _, _) in enumerate(frames) if e.any()]
    for i in range(cut[2]):
        s, _ = one(DEFAULT.params, s, *inputs(frames[i]))
    for i in (cut[2], cut[-1]):
        pts, valid, e, ray, t = inputs(frames[i])
        table = cluster.cluster_points(pts, valid, 10, cfg, views=cluster.PointViews(edge=e, ray_noise=ray))
        g = grad(DEFAULT.params.filter, s, table, t)
        for name in ("r_diag", "q_diag", "q_acc", "imm_quiet"):
            assert np.all(np.isfinite(np.asarray(getattr(g, name)))), (i, name)
        s, _ = one(DEFAULT.params, s, pts, valid, e, ray, t)
        assert bool(np.asarray(s.sphered)[np.asarray(s.alive)].all())


@pytest.mark.parametrize("gating", ["fixed", "mahalanobis"])
def test_both_gates_compare_a_centred_track_with_the_centroid_it_predicts(gating):
    """A track measured at its sphere's centre, which lies 8 cm behind the visible centroid
    (``offset``), at rest: a cluster at that centroid is inside its gate under both gating
    modes (the paper's fixed d_th1 = 7.5 cm included), a cluster at the centre itself is not
    under the fixed gate, and the same track without ``sphered`` gates the centre, not the
    centroid (the oracle: the paper's distance test on ``z_last - offset``)."""
    centre, offset = np.float32([0.3, 0.0, 1.0]), np.float32([0.0, 0.0, 0.08])
    params = load_config("paper").params.replace(round_fit=0.1)
    cfg = Config(num_cameras=0, max_points=64, max_tracks=2, max_clusters=4, gating=gating)
    s = tracks.empty_state(cfg)
    n = s.x.shape[1]
    x = np.zeros((2, n), np.float32)
    x[0, :3] = centre
    s = dataclasses.replace(
        s, x=jnp.asarray(x), P=jnp.tile(1e-4 * jnp.eye(n), (2, 1, 1)), z_last=jnp.asarray(np.stack([centre, centre])),
        alive=jnp.asarray([True, False]), has_velocity=jnp.asarray([True, False]), hits=jnp.asarray([5, 0], jnp.int32),
        n_points=jnp.asarray([30, 0], jnp.int32), volume=jnp.asarray([1e-3, 0.0], jnp.float32),
        box_lo=jnp.full((2, 3), -0.09), box_hi=jnp.full((2, 3), 0.09),
        sphered=jnp.asarray([True, False]), offset=jnp.asarray(np.stack([offset, offset])))
    since = jnp.zeros((2,), jnp.float32)

    def gated(state, at):
        cent = np.tile(at, (4, 1)).astype(np.float32)
        table = clusters_of(cent, np.full(4, 30), np.full(4, 1e-3), np.array([True, False, False, False]))
        a = jax.jit(lambda st, tb: tracks._associate(params, st, st.x, st.P, since, tb, cfg))(state, table)
        return bool(a.gate[0, 0])

    assert gated(s, centre - offset)
    plain = dataclasses.replace(s, sphered=jnp.asarray([False, False]))
    assert gated(plain, centre)
    if gating == "fixed":
        assert not gated(s, centre)
        assert not gated(plain, centre - offset)
