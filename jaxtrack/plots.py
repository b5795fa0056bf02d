"""The paper's figures, drawn with matplotlib (Agg backend, PNG files).

* :func:`fig6_pendulum` — Fig. 6: tracked x, y, z and estimated velocity of the pendulum over
  time against ground truth.
* :func:`fig5_scene` — Fig. 5: 3-D views of the robot, the clusters, the last five centres of
  each track and its velocity arrow, at several time stamps.
* :func:`speed_sweep_plot` — the paper's speed limits as an experiment: fraction of correctly
  tracked objects against entry speed and against velocity jump, with ``d_th2/T_s`` and
  ``d_th1/T_s`` marked.
* :func:`demo_figures` — all of the above from a ``jaxtrack demo`` run.

Every function takes plain numpy arrays (or the report dict) and a path, and returns the path.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np

__all__ = ["fig6_pendulum", "fig5_scene", "speed_sweep_plot", "demo_figures", "scene_frame", "HISTORY"]

#: number of past track centres drawn per track in Fig. 5 (the paper: the last five).
HISTORY = 5
_DPI = 110


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> str:
    from .io.files import save_figure

    try:
        return save_figure(fig, path, dpi=_DPI, bbox_inches="tight")
    finally:
        _plt().close(fig)


# --------------------------------------------------------------------------------------
# Fig. 6
# --------------------------------------------------------------------------------------


def fig6_pendulum(path, t, track: tuple, truth: tuple, *, measured: Optional[np.ndarray] = None,
                  title: str = "Pendulum: tracked position and velocity", settle: Optional[float] = None) -> str:
    """Fig. 6: x, y, z (m) and velocity (m/s) of one object over time, track vs truth.

    Args:
      t: (T,) s. track: (position, velocity), each (T,3), of the track (NaN where not
        tracked). truth: (position, velocity), each (T,3), the ground truth (true centre
        and its velocity).
      measured: optional (T,3) measured centroids (the visible surface) drawn as dots.
      settle: optional time (s) from which the velocity error is scored, shaded before.
    """
    (position, velocity), (true_position, true_velocity) = track, truth
    plt = _plt()
    fig, axes = plt.subplots(4, 2, figsize=(12, 9.5), sharex=True, gridspec_kw={"width_ratios": [3, 1.2]})
    labels = "xyz"
    t = np.asarray(t, np.float64)
    for i in range(3):
        ax = axes[i, 0]
        ax.plot(t, true_position[:, i], color="0.55", lw=2.2, label="truth (centre)")
        if measured is not None:
            ax.plot(t, measured[:, i], ".", ms=1.5, color="tab:green", alpha=0.6, label="visible centroid (truth)")
        ax.plot(t, position[:, i], color="tab:blue", lw=1.0, label="track")
        ax.set_ylabel(f"{labels[i]} (m)")
        ax.grid(alpha=0.3)
        err = position[:, i] - true_position[:, i]
        axes[i, 1].plot(t, 1e3 * err, color="tab:red", lw=0.8)
        axes[i, 1].set_ylabel(f"{labels[i]} error (mm)")
        axes[i, 1].grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=3)
    ax = axes[3, 0]
    colors = ("tab:blue", "tab:orange", "tab:purple")
    for i in range(3):
        ax.plot(t, true_velocity[:, i], color=colors[i], lw=2.2, alpha=0.35)
        ax.plot(t, velocity[:, i], color=colors[i], lw=0.9, label=f"v{labels[i]} track")
    ax.plot([], [], color="0.5", lw=2.2, alpha=0.5, label="truth (thick)")
    ax.set_ylabel("velocity (m/s)")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, ncol=4)
    verr = np.linalg.norm(velocity - true_velocity, axis=1)
    axes[3, 1].plot(t, verr, color="tab:red", lw=0.8)
    axes[3, 1].set_ylabel("|v error| (m/s)")
    axes[3, 1].set_xlabel("time (s)")
    axes[3, 1].grid(alpha=0.3)
    if settle is not None:
        for a in axes[:, 1]:
            a.axvspan(t[0], settle, color="0.9", zorder=0)
        axes[3, 1].text(settle, axes[3, 1].get_ylim()[1] * 0.9, " scored from here", fontsize=8, va="top")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


# --------------------------------------------------------------------------------------
# Fig. 5
# --------------------------------------------------------------------------------------


def scene_frame(t: float, robot_points=None, robot_skeleton=None, cluster_points: Sequence = (),
                tracks: Sequence = (), truth_centers=None) -> dict:
    """One panel of Fig. 5.

    Args:
      t: stamp (s). robot_points: (Nr,3) depth points on the robot (removed by the self-filter).
      robot_skeleton: (L,3) link origins in kinematic order (drawn as a polyline).
      cluster_points: list of (Nk,3) point sets, one per cluster.
      tracks: list of dicts ``{"id", "history" (<=HISTORY,3) oldest first, "velocity" (3,),
        "confirmed"}``.
      truth_centers: (O,3) true object centres (drawn as crosses) or None.
    """
    return dict(t=float(t), robot_points=robot_points, robot_skeleton=robot_skeleton,
                cluster_points=list(cluster_points), tracks=list(tracks), truth_centers=truth_centers)


def _scene_limits(frames: Sequence[dict]) -> list:
    """((x0,x1), (y0,y1), (z0,z1)): a cube around everything the panels draw, 0.1 m margin."""
    pts = []
    for f in frames:
        for k in ("robot_points", "robot_skeleton", "truth_centers"):
            if f.get(k) is not None and len(f[k]):
                pts.append(np.asarray(f[k]).reshape(-1, 3))
        pts += [np.asarray(c).reshape(-1, 3) for c in f["cluster_points"] if len(c)]
        pts += [np.asarray(tr["history"]).reshape(-1, 3) for tr in f["tracks"]]
    allp = np.concatenate(pts) if pts else np.zeros((1, 3))
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    lo, hi = allp.min(0) - 0.1, allp.max(0) + 0.1
    c, r = 0.5 * (lo + hi), 0.5 * np.max(hi - lo)
    return [(c[i] - r, c[i] + r) for i in range(3)]


def _draw_tracks(ax, tracks: Sequence[dict], arrow_seconds: float) -> None:
    """Track histories, velocity arrows and one label per place (duplicate tracks on one
    object are listed together)."""
    labels = []
    for tr in tracks:
        h = np.asarray(tr["history"]).reshape(-1, 3)
        col = "tab:red" if tr.get("confirmed", True) else "tab:orange"
        ax.plot(h[:, 0], h[:, 1], h[:, 2], "-o", color=col, ms=4.5, lw=1.5)
        v = np.asarray(tr["velocity"], np.float64) * arrow_seconds
        p = h[-1]
        ax.quiver(p[0], p[1], p[2], v[0], v[1], v[2], color="tab:blue", lw=1.8, arrow_length_ratio=0.25)
        labels.append((p, f"id {tr['id']}: {np.linalg.norm(tr['velocity']):.2f} m/s"))
    placed = []
    for p, text in labels:
        for q in placed:
            if np.linalg.norm(q[0] - p) < 0.08:
                q[1].append(text)
                break
        else:
            placed.append((p, [text]))
    for p, texts in placed:
        more = f" (+{len(texts) - 3} more)" if len(texts) > 3 else ""
        ax.text(p[0], p[1], p[2] + 0.08, "\n".join(texts[:3]) + more, fontsize=7)


def _draw_panel(ax, f: dict, cmap, arrow_seconds: float, limits) -> None:
    """One :func:`scene_frame` on a 3-D axis."""
    if f.get("robot_points") is not None and len(f["robot_points"]):
        rp = np.asarray(f["robot_points"])
        ax.scatter(rp[:, 0], rp[:, 1], rp[:, 2], s=0.6, c="0.55", alpha=0.35, depthshade=False)
    if f.get("robot_skeleton") is not None:
        sk = np.asarray(f["robot_skeleton"])
        ax.plot(sk[:, 0], sk[:, 1], sk[:, 2], "-o", color="0.25", lw=3, ms=3)
    for k, cp in enumerate(f["cluster_points"]):
        cp = np.asarray(cp)
        if len(cp):
            ax.scatter(cp[:, 0], cp[:, 1], cp[:, 2], s=2.0, color=cmap(k % 10), alpha=0.6, depthshade=False)
    _draw_tracks(ax, f["tracks"], arrow_seconds)
    if f.get("truth_centers") is not None and len(f["truth_centers"]):
        tc = np.asarray(f["truth_centers"])
        ax.scatter(tc[:, 0], tc[:, 1], tc[:, 2], marker="x", s=30, c="k", depthshade=False)
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_zlim(*limits[2])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.view_init(elev=22, azim=-60)
    ax.set_title(f"t = {f['t']:.2f} s", fontsize=10)


def fig5_scene(path, frames: Sequence[dict], *, arrow_seconds: float = 1.0, limits=None,
               title: str = "Tracked clusters around the robot") -> str:
    """Fig. 5: one 3-D panel per time stamp (:func:`scene_frame` dicts).

    Velocity arrows show the displacement over ``arrow_seconds``. ``limits``: ((x0,x1),
    (y0,y1), (z0,z1)) in m; default: the extent of everything drawn.
    """
    from matplotlib.lines import Line2D

    plt = _plt()
    n = max(1, len(frames))
    cols = min(n, 2)
    rows = int(np.ceil(n / cols))
    fig = plt.figure(figsize=(6.2 * cols, 5.6 * rows))
    cmap = plt.get_cmap("tab10")
    limits = _scene_limits(frames) if limits is None else limits
    for j, f in enumerate(frames):
        _draw_panel(fig.add_subplot(rows, cols, j + 1, projection="3d"), f, cmap, arrow_seconds, limits)
    handles = [Line2D([], [], color="0.6", marker=".", ls="", label="robot points (self-filtered)"),
               Line2D([], [], color="0.25", marker="o", lw=3, label="robot links (FK)"),
               Line2D([], [], color=cmap(0), marker=".", ls="", label="cluster points"),
               Line2D([], [], color="tab:red", marker="o", label=f"last {HISTORY} track centres"),
               Line2D([], [], color="tab:blue", lw=1.8, label=f"velocity x {arrow_seconds:g} s"),
               Line2D([], [], color="k", marker="x", ls="", label="true centre")]
    fig.legend(handles=handles, loc="lower center", ncol=6, fontsize=8, frameon=False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.04, 1, 0.97))
    return _save(fig, path)


# --------------------------------------------------------------------------------------
# Speed limits
# --------------------------------------------------------------------------------------


def speed_sweep_plot(path, sweep: dict, title: str = "Speed limits of the gates (speed_sweep)") -> str:
    """Fraction of correctly tracked objects vs entry speed (left) and vs velocity jump
    (right), ``d_th2/T_s`` and ``d_th1/T_s`` marked. ``sweep``: ``report['speed_sweep']``."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.2))
    panels = (
        (axes[0], sweep.get("entry_fraction_by_speed", {}), sweep.get("entry_linked_fraction_by_speed", {}),
         sweep["d_th2_over_Ts"], "entry speed (m/s)", "tracked from its second frame",
         "linked at the second frame only", r"$d_{th2}/T_s$"),
        (axes[1], sweep.get("jump_fraction_by_jump", {}), None, sweep["d_th1_over_Ts"], "velocity jump (m/s)",
         "same track through the jump", None, r"$d_{th1}/T_s$"),
    )
    for ax, frac, frac2, limit, xlabel, lab, lab2, limlab in panels:
        if frac:
            x = np.array([float(k) for k in frac])
            y = np.array([v["fraction"] for v in frac.values()])
            n = [v["n"] for v in frac.values()]
            ax.plot(x, y, "o-", color="tab:blue", label=f"{lab} (n = {min(n)}..{max(n)} per value)")
            if frac2:
                x2 = np.array([float(k) for k in frac2])
                ax.plot(x2, [v["fraction"] for v in frac2.values()], "s--", color="tab:green", ms=4, alpha=0.8, label=lab2)
        else:
            ax.text(0.5, 0.5, "no objects of this kind", transform=ax.transAxes, ha="center")
        ax.axvline(limit, color="tab:red", ls="--", lw=1.5, label=f"{limlab} = {limit:.2f} m/s")
        ax.axvspan(0.95 * limit, 1.05 * limit, color="tab:red", alpha=0.08, label="limit +- 5 %")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("fraction correctly tracked")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    axes[0].set_title("new objects: second-frame gate d_th2")
    axes[1].set_title("tracked objects: predicted-position gate d_th1")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


# --------------------------------------------------------------------------------------
# From a demo run
# --------------------------------------------------------------------------------------


def distance_over_time(path, t, tracks, slot, names, *, margin: float = 0.0, true_gap=None,
                       title: str = "Distance to the robot") -> str:
    """Each object's minimum distance to the robot over time: the tracked value
    (``TrackTable.robot_distance`` of the track matched to the object; coasting frames
    marked) against the true surface gap when given, with the self-filter margin (points
    closer than it are removed as robot, so an object inside it cannot be seen).

    t (T,) s; tracks: stacked host TrackTable (T, M); slot (T, O) track slot per object
    (-1 none); names (O,); true_gap (T, O) m or None.
    """
    plt = _plt()
    t = np.asarray(t, np.float64)
    fig, ax = plt.subplots(figsize=(8, 3.6))
    rows = np.arange(len(t))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for o, name in enumerate(names):
        c = colors[o % len(colors)]
        s = np.asarray(slot)[:, o]
        ok = s >= 0
        d = np.full(len(t), np.nan)
        d[ok] = tracks.robot_distance[rows[ok], s[ok]]
        d[~np.isfinite(d)] = np.nan
        ax.plot(t, d, color=c, lw=1.4, label=f"{name} (tracked)")
        coast = np.zeros(len(t), bool)
        coast[ok] = tracks.status[rows[ok], s[ok]] == 3  # TRACK_COASTING
        if coast.any():
            ax.plot(t[coast], d[coast], "o", color=c, ms=3, mfc="none", label=f"{name} coasting")
        if true_gap is not None:
            g = np.where(np.isfinite(true_gap[:, o]), true_gap[:, o], np.nan)
            ax.plot(t, g, "--", color=c, lw=0.9, label=f"{name} (true gap)")
    ax.axhline(margin, color="k", lw=1.0, ls=":", label=f"self-filter margin {margin * 100:.0f} cm")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("min. distance to robot (m)")
    ax.set_ylim(bottom=min(0.0, ax.get_ylim()[0]))
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=3, fontsize=8, frameon=False)
    return _save(fig, path)


def _pick_frames(counted: np.ndarray, alive: np.ndarray, n: int = 4) -> list:
    """``n`` frame indices spread over the frames with the most objects and tracks."""
    score = counted.sum(1) + 0.0
    best = np.flatnonzero((score == score.max()) & (alive > 0))
    if len(best) < n:
        best = np.flatnonzero(alive > 0)
    if len(best) == 0:
        best = np.arange(len(counted))
    q = np.linspace(0.1, 0.9, n) if len(best) > n else np.linspace(0, 1, min(n, len(best)))
    return sorted({int(best[int(round(v * (len(best) - 1)))]) for v in q})


def _frame_points(rec, i, step: int = 4):
    from .cameras import deproject_numpy

    pts = [deproject_numpy(rec.depth[i, c, ::step, ::step],
                           np.asarray(rec.intrinsics[c], np.float64) / np.array([step, step, step, step]),
                           rec.extrinsics[c]) for c in range(rec.depth.shape[1])]
    p = np.concatenate(pts)
    return p[np.all(np.isfinite(p), axis=1)]


#: the files ``demo_figures`` may write in its output directory
DEMO_FIGURES = {"fig5": "fig5_scene.png", "fig6": "fig6_pendulum.png", "speed_sweep": "speed_sweep.png"}


def demo_figures(outdir, rec, out, slot, report: dict, robot=None, params=None) -> dict:
    """Draw every figure a demo run has data for; returns {name: path}."""
    from .metrics import truth_mask

    outdir = Path(outdir)
    files = {}
    truth = rec.truth
    names = list(truth.names)
    T = len(rec)
    settle = report.get("metrics", {}).get("settle", 1.0)
    tt = np.arange(T)
    # Fig. 6 for the pendulum, else for the first object
    if names:
        o = names.index("pendulum") if "pendulum" in names else 0
        s = slot[:, o]
        ok = s >= 0
        pos = np.full((T, 3), np.nan)
        vel = np.full((T, 3), np.nan)
        pos[ok] = out.tracks.position[tt[ok], s[ok]]
        vv = out.tracks.velocity_valid[tt[ok], s[ok]]
        vel[np.flatnonzero(ok)[vv]] = out.tracks.velocity[tt[ok], s[ok]][vv]
        first = np.flatnonzero(ok)
        st = rec.stamps[first[0]] + settle if len(first) else None
        files["fig6"] = fig6_pendulum(outdir / DEMO_FIGURES["fig6"], rec.stamps, (pos, vel),
                                      (truth.center[:, o], truth.velocity[:, o]), measured=truth.visible_centroid[:, o],
                                      title=f"{names[o]}: tracked position and velocity vs ground truth "
                                            f"(scenario {report['scenario']})", settle=st)
    # Fig. 5
    _, counted = truth_mask(truth)
    alive = np.sum((out.tracks.id >= 0) & (out.tracks.status > 0), axis=1)
    idx = _pick_frames(counted, alive)
    sdf_fn = fk_fn = None
    if robot is not None:
        import jax

        from .robot import forward_kinematics, robot_signed_distance

        fk_fn = jax.jit(forward_kinematics)
        sdf_fn = jax.jit(lambda r, q, p: robot_signed_distance(r, forward_kinematics(r, q), p))
    margin = float(np.asarray(params.perception.robot_margin)) if params is not None else 0.02
    crop_hi = np.asarray(params.perception.crop_max) if params is not None else np.array([2.0, 2.0, 2.0])
    crop_lo = np.asarray(params.perception.crop_min) if params is not None else np.array([-2.0, -2.0, 0.02])
    panels = []
    for i in idx:
        p = _frame_points(rec, i)
        p = p[np.all((p >= crop_lo) & (p <= crop_hi), axis=1)]
        robot_pts, skel = None, None
        if sdf_fn is not None:
            d = np.asarray(sdf_fn(robot, rec.joints[i], p.astype(np.float32)))
            robot_pts = p[d <= margin][::3]  # a third of them is plenty to show the arm
            p = p[d > margin]
            skel = np.asarray(fk_fn(robot, rec.joints[i]))[:, :3, 3]
        cl = out.clusters
        cpts = []
        for k in np.flatnonzero(cl.valid[i]):
            inside = np.all((p >= cl.bbox_min[i, k] - 1e-3) & (p <= cl.bbox_max[i, k] + 1e-3), axis=1)
            cpts.append(p[inside])
        trs = []
        tr = out.tracks
        for m in np.flatnonzero((tr.id[i] >= 0) & (tr.status[i] > 0)):
            tid = tr.id[i, m]
            lo = max(0, i - HISTORY + 1)
            hist = [tr.position[j, np.flatnonzero(tr.id[j] == tid)[0]] for j in range(lo, i + 1) if np.any(tr.id[j] == tid)]
            trs.append({"id": int(tid), "history": np.asarray(hist), "velocity": tr.velocity[i, m],
                        "confirmed": bool(tr.status[i, m] == 2)})
        tc = truth.center[i][counted[i]]
        panels.append(scene_frame(rec.stamps[i], robot_pts, skel, cpts, trs, tc))
    files["fig5"] = fig5_scene(outdir / DEMO_FIGURES["fig5"], panels,
                               title=f"Clusters, last {HISTORY} track centres and velocities (scenario {report['scenario']})")
    if report.get("speed_sweep"):
        files["speed_sweep"] = speed_sweep_plot(outdir / DEMO_FIGURES["speed_sweep"], report["speed_sweep"])
    return files
