"""jaxtrack.io.replay: a recording through the frame-by-frame loop gives the same tracks as
Tracker.run (lax.scan) on the same frames; the outputs (MCAP tracks, CSV) agree."""

import csv
import json

import numpy as np
import pytest

pytest.importorskip("jaxtrack.pipeline")

from conftest import box_recording  # noqa: E402
from jaxtrack import io as jio  # noqa: E402
from jaxtrack.io.replay import CSV_COLUMNS, track_recording  # noqa: E402
from jaxtrack.types import Config, Params  # noqa: E402

POS_TOL = 1e-5  # step-by-step vs scan: same float32 ops, tiny reassociation differences


@pytest.mark.slow
def test_replay_matches_scan(tmp_path):
    from jaxtrack.pipeline import Tracker

    rec = box_recording()  # one camera, a box moving along x
    src = tmp_path / "box.mcap"
    jio.write_recording(src, rec, depth_encoding="32FC1")
    cfg = Config(num_cameras=1, image_height=24, image_width=32, voxel_size=0.05, grid_origin=(-1.0, -1.0, -0.2),
                 grid_shape=(40, 40, 16), max_voxels=512, max_clusters=8, max_tracks=4)
    params = Params().replace(crop_min=[-1.0, -1.0, 0.0], min_cluster_points=3)
    tracker = Tracker(cfg, params, None)
    out, table = tmp_path / "tracks.mcap", tmp_path / "tracks.csv"
    summary = track_recording(src, tracker, out=out, csv=table, progress=False, joint_topic=False)
    assert summary["frames"] == len(rec) and not summary["interrupted"]
    assert summary["tracks_seen"] >= 1 and summary["step_ms_median"] > 0
    assert summary["step_ms_p99"] >= summary["step_ms_median"]

    back = jio.read_recording(src, joint_topic=False)
    _, scan = tracker.run(tracker.init(), back.stacked())
    ids = np.asarray(scan.tracks.id)
    alive = (ids >= 0) & (np.asarray(scan.tracks.status) != 0)

    msgs = [json.loads(m.data) for m in jio_messages(out)]
    assert len(msgs) == len(rec)
    rows = list(csv.DictReader(open(table)))
    assert rows and list(rows[0]) == CSV_COLUMNS
    assert len(rows) == int(alive.sum()) == sum(len(m["tracks"]) for m in msgs)
    for k, m in enumerate(msgs):
        assert [t["id"] for t in m["tracks"]] == ids[k][alive[k]].tolist()
        got = np.array([t["position"] for t in m["tracks"]]).reshape(-1, 3)
        np.testing.assert_allclose(got, np.asarray(scan.tracks.position)[k][alive[k]], atol=POS_TOL)


def jio_messages(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [m for _, _, m in make_reader(f).iter_messages(topics=[jio.writer.TRACKS_TOPIC])]
