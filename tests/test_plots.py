"""The figure functions on synthetic data: each writes a readable, non-trivial PNG."""

import numpy as np
import pytest

from jaxtrack import plots

#: a figure must be at least this many pixels on each side to be readable
MIN_SIDE_PX = 300
#: ... and not a blank canvas: this fraction of its pixels differs from the background
MIN_INK_FRACTION = 0.01


def _check_png(path):
    import matplotlib.image as mpimg

    img = mpimg.imread(path)
    assert img.ndim == 3 and min(img.shape[:2]) >= MIN_SIDE_PX, img.shape
    rgb = img[..., :3]
    ink = np.any(np.abs(rgb - rgb[0, 0]) > 0.05, axis=-1).mean()
    assert ink > MIN_INK_FRACTION, f"{path}: looks blank ({ink:.4f} of the pixels drawn)"
    return img


def test_fig6_pendulum(tmp_path):
    t = np.arange(0, 4, 1 / 45)
    w = 2 * np.pi * 0.5
    true_p = np.stack([0.5 + 0.1 * np.sin(w * t), 0.3 + 0.02 * np.cos(w * t), 1.4 + 0 * t], 1)
    true_v = np.stack([0.1 * w * np.cos(w * t), -0.02 * w * np.sin(w * t), 0 * t], 1)
    rng = np.random.default_rng(0)
    pos = true_p + rng.normal(0, 0.003, true_p.shape)
    vel = true_v + rng.normal(0, 0.02, true_v.shape)
    pos[:5] = np.nan  # not tracked yet
    out = plots.fig6_pendulum(tmp_path / "f6.png", t, (pos, vel), (true_p, true_v), measured=true_p + 0.01, settle=1.0)
    _check_png(out)


def test_fig5_scene(tmp_path):
    rng = np.random.default_rng(1)
    frames = []
    for k in range(3):
        ball = rng.normal([0.5, 0.3 + 0.1 * k, 1.3], 0.03, (200, 3))
        robot_pts = rng.uniform([-0.1, -0.1, 0.0], [0.1, 0.1, 0.8], (500, 3))
        hist = np.array([[0.5, 0.3 + 0.1 * k - 0.02 * j, 1.3] for j in range(plots.HISTORY)][::-1])
        frames.append(plots.scene_frame(
            t=k * 0.5, robot_points=robot_pts, robot_skeleton=np.array([[0, 0, 0], [0, 0, 0.4], [0.2, 0, 0.7]]),
            cluster_points=[ball], tracks=[{"id": 3, "history": hist, "velocity": np.array([0, 0.9, 0]), "confirmed": True}],
            truth_centers=np.array([[0.5, 0.3 + 0.1 * k, 1.3]])))
    out = plots.fig5_scene(tmp_path / "f5.png", frames)
    _check_png(out)


def test_speed_sweep_plot(tmp_path):
    v2, v1 = 9.0, 3.375
    sweep = {
        "d_th2_over_Ts": v2, "d_th1_over_Ts": v1,
        "entry_fraction_by_speed": {f"{v:g}": {"fraction": float(v < v2), "n": 3} for v in (1, 5, 8.5, 9.5, 12)},
        "entry_linked_fraction_by_speed": {f"{v:g}": {"fraction": float(v < v2), "n": 3} for v in (1, 5, 8.5, 9.5, 12)},
        "jump_fraction_by_jump": {f"{v:g}": {"fraction": float(v < v1), "n": 2} for v in (1, 2, 3, 4, 5)},
    }
    out = plots.speed_sweep_plot(tmp_path / "sweep.png", sweep)
    _check_png(out)


def test_speed_sweep_plot_without_jumps(tmp_path):
    sweep = {"d_th2_over_Ts": 9.0, "d_th1_over_Ts": 3.375,
             "entry_fraction_by_speed": {"1": {"fraction": 1.0, "n": 1}}, "jump_fraction_by_jump": {}}
    _check_png(plots.speed_sweep_plot(tmp_path / "s.png", sweep))


@pytest.mark.parametrize("n_counted", [0, 2])
def test_pick_frames_spreads_over_the_busiest_frames(n_counted):
    counted = np.zeros((100, 2), bool)
    counted[40:90, :n_counted] = True
    alive = np.ones(100, int)
    idx = plots._pick_frames(counted, alive, 4)
    assert len(idx) == 4 and idx == sorted(idx)
    if n_counted:
        assert all(40 <= i < 90 for i in idx)
