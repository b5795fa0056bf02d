"""Live view while tracking: a Foxglove WebSocket server (``foxglove-sdk``) streaming the
merged cloud, the robot and the tracks; open ``ws://localhost:8765`` in the Foxglove app.

Why Foxglove and not Rerun: the Foxglove SDK's server is a small in-process WebSocket
endpoint with typed (protobuf) scene, point-cloud and transform messages that the same
Foxglove app also uses for the MCAP files ``jaxtrack track --out`` writes, so one viewer
serves recordings, outputs and the live loop; it sends nothing and costs nothing while no
client is subscribed. Rerun's viewer is a separate native application with its own
recording format.

Topics (base frame):

* ``/jaxtrack/live/points`` (``foxglove.PointCloud``): every ``stride``-th pixel of every
  depth camera (and every ``stride``-th cloud point), coloured: robot points (signed
  distance to the posed robot within the self-filter margin) orange, points in a tracked
  cluster's box in the track's colour, points in other clusters white, the rest grey.
* ``/jaxtrack/live/robot`` (``foxglove.SceneUpdate``): the robot's solids posed by forward
  kinematics (boxes, cylinders, spheres, capsules as cylinders) and its link skeleton.
* ``/jaxtrack/live/tracks`` (``foxglove.SceneUpdate``): per track a sphere, its box, a
  velocity arrow, a label with id, speed and distance to the robot, and a line to the
  nearest robot point; coasting tracks grey.

Never blocking the tracking loop: ``LiveView.publish`` only stores the frame in a
one-slot mailbox (a newer frame replaces one the worker has not taken: counted in
``dropped``) and returns; a daemon worker thread builds and sends the messages. While no
client is subscribed, and for frames within ``1 / max_hz`` (default 15 Hz) of the last one
handed over, ``publish`` returns at once (counted in ``skipped``).
"""

from __future__ import annotations

import threading
import time

import numpy as np

from .errors import UsageError

__all__ = ["LiveView", "TOPICS", "pace", "bench_live"]

TOPICS = ("/jaxtrack/live/points", "/jaxtrack/live/robot", "/jaxtrack/live/tracks")
ROBOT_RGBA = (1.0, 0.55, 0.1, 255)
_ROBOT_RGB8 = (255, 140, 26)
_OTHER_RGB8 = (150, 150, 150)
_CLUSTER_RGB8 = (255, 255, 255)
#: the robot colouring's point capacity grows in steps of this many points (one compilation each)
_CAP_STEP = 2048


def pace(first_stamp_ns: int, stamp_ns: int, wall0: float, rate: float) -> float:
    """Sleep until ``stamp_ns`` is due when replaying at ``rate`` x real time (``rate``
    <= 0: as fast as possible). Returns the seconds slept."""
    if rate <= 0:
        return 0.0
    due = wall0 + (stamp_ns - first_stamp_ns) * 1e-9 / rate
    wait = due - time.perf_counter()
    if wait > 0:
        time.sleep(wait)
        return wait
    return 0.0


class _Subscribers:
    """foxglove ServerListener counting subscriptions (the worker idles at zero)."""

    def __init__(self):
        self.count = 0
        self._lock = threading.Lock()

    def on_subscribe(self, client, channel):
        with self._lock:
            self.count += 1

    def on_unsubscribe(self, client, channel):
        with self._lock:
            self.count = max(self.count - 1, 0)


def _rays(shape, intrinsics, stride):
    """Per-camera pinhole rays of every ``stride``-th pixel, (C, h, w, 2): ``((u - cx) / fx,
    (v - cy) / fy)``; a point is ``(rx * z, ry * z, z)`` in the camera frame."""
    c, h, w = shape
    v, u = np.mgrid[0:h, 0:w]
    u = (u * stride).astype(np.float32)
    v = (v * stride).astype(np.float32)
    k = np.asarray(intrinsics, np.float32).reshape(c, 4)
    fx, fy, cx, cy = (k[:, i, None, None] for i in range(4))
    return np.stack([(u - cx) / fx, (v - cy) / fy], -1)


def _deproject_strided(depth, intrinsics, extrinsics, camera_valid, stride, rays=None):
    """Every ``stride``-th pixel of (C, H, W) depth -> (N, 3) base-frame points (finite,
    depth > 0) in numpy; the same pinhole model as ``jaxtrack.cameras.deproject``.
    ``rays``: :func:`_rays` of these cameras (computed when not given)."""
    d = np.asarray(depth, np.float32)[:, ::stride, ::stride]
    if rays is None:
        rays = _rays(d.shape, intrinsics, stride)
    out = []
    for i in range(d.shape[0]):
        if camera_valid is not None and not camera_valid[i]:
            continue
        z = d[i]
        ok = np.isfinite(z) & (z > 0)
        zz = z[ok]
        pc = np.stack([rays[i, :, :, 0][ok] * zz, rays[i, :, :, 1][ok] * zz, zz], -1)
        T = np.asarray(extrinsics[i], np.float32)
        out.append(pc @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(out) if out else np.zeros((0, 3), np.float32)


def _colour_clusters(pts, rgb, clusters, owner: dict) -> None:
    """Paint the points inside each valid cluster's box: the owning track's colour, white
    for a cluster no track measured. Points outside every box are tested once."""
    from .io.markers import PALETTE

    valid = np.flatnonzero(np.asarray(clusters.valid))
    if not len(valid) or not len(pts):
        return
    lo, hi = np.asarray(clusters.bbox_min)[valid], np.asarray(clusters.bbox_max)[valid]
    near = np.flatnonzero(np.all((pts >= lo.min(0)) & (pts <= hi.max(0)), axis=1))
    sub = pts[near]
    for k, a, b in zip(valid, lo, hi):
        inside = near[np.all((sub >= a) & (sub <= b), axis=1)]
        tid = owner.get(int(k))
        rgb[inside] = _CLUSTER_RGB8 if tid is None else (PALETTE[tid % len(PALETTE)] * 255).astype(np.uint8)


class LiveView:
    """A Foxglove WebSocket server fed from the tracking loop; see the module docstring.

    Args:
      robot: the Robot (self-filter colouring and robot drawing) or None.
      port: TCP port (0 = any free one; ``self.port`` tells which). host: bind address
        (default loopback only; ``0.0.0.0`` to serve other machines).
      base_frame: frame of everything sent. stride: pixel / point subsampling of the cloud.
      margin, scale: the self-filter's ``robot_margin`` and ``robot_scale`` for colouring.
      max_hz: at most this many frames per second are handed to the worker (a viewer
        needs no more; 0 = every frame); the others are counted in ``skipped``.
    """

    def __init__(self, robot=None, *, port: int = 8765, host: str = "127.0.0.1", base_frame: str = "base_link",
                 stride: int = 4, margin: float = 0.02, scale=1.0, max_hz: float = 15.0):
        import foxglove
        from foxglove.channels import PointCloudChannel, SceneUpdateChannel

        if stride < 1:
            raise UsageError(f"live view stride must be >= 1, got {stride}")
        self.robot, self.base_frame, self.stride = robot, base_frame, int(stride)
        self.margin, self.scale = float(margin), scale
        self.min_period_ns = int(1e9 / max_hz) if max_hz > 0 else 0
        self._last_ns = None
        self.ctx = foxglove.Context()
        self.listener = _Subscribers()
        try:
            self.server = foxglove.start_server(name="jaxtrack", host=host, port=int(port), context=self.ctx,
                                                server_listener=self.listener)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types
            raise UsageError(f"--live: cannot serve on {host}:{port} ({exc}); pick another --port") from exc
        self.port = self.server.port
        self._points = PointCloudChannel(TOPICS[0], context=self.ctx)
        self._robot_ch = SceneUpdateChannel(TOPICS[1], context=self.ctx)
        self._tracks_ch = SceneUpdateChannel(TOPICS[2], context=self.ctx)
        self._robot_fn = None
        self._rays_key = self._rays = None
        self._slot = None
        self._cv = threading.Condition()
        self._stop = False
        self.published = self.dropped = self.skipped = 0
        self.send_s: list = []
        self.errors: list = []
        self._thread = threading.Thread(target=self._work, name="jaxtrack-live", daemon=True)
        self._thread.start()

    # ---- the tracking loop's side -----------------------------------------------------

    @property
    def clients(self) -> int:
        return self.listener.count

    def publish(self, stamp_ns: int, frame, output, records: list) -> None:
        """Hand one frame to the worker (host-side ``Frame``, ``Output`` and
        ``markers.track_records``). O(1); never waits for the network or the worker."""
        if self.listener.count == 0 or (self._last_ns is not None and 0 <= stamp_ns - self._last_ns < self.min_period_ns):
            self.skipped += 1
            return
        self._last_ns = int(stamp_ns)
        with self._cv:
            if self._slot is not None:
                self.dropped += 1
            self._slot = (int(stamp_ns), frame, output, records)
            self._cv.notify()

    def close(self) -> dict:
        """Stop the worker and the server; returns the counters."""
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(timeout=5.0)
        self.server.stop()
        return self.stats()

    def stats(self) -> dict:
        return {"port": self.port, "published": self.published, "dropped": self.dropped, "skipped": self.skipped,
                "errors": list(self.errors[:3])}

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until the worker took the last published frame (tests, end of a run)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._cv:
                if self._slot is None and not self._busy:
                    return True
            time.sleep(0.005)
        return False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # ---- the worker ---------------------------------------------------------------------

    _busy = False

    def _work(self):
        while True:
            with self._cv:
                while self._slot is None and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                item, self._slot = self._slot, None
                self._busy = True
            try:
                t0 = time.perf_counter()
                self._send(*item)
                self.send_s.append(time.perf_counter() - t0)
                self.published += 1
            except Exception as exc:  # noqa: BLE001 - a viewer problem must not stop tracking
                self.errors.append(f"{type(exc).__name__}: {exc}")
            finally:
                self._busy = False

    def _robot_view(self, joints, points):
        """(sdf (N,) of the points to the posed robot, link transforms (L,4,4), Shapes)."""
        import jax
        import jax.numpy as jnp

        from .robot import forward_kinematics, robot_shapes, robot_signed_distance

        if self._robot_fn is None:
            def fn(robot, q, p, scale):
                T = forward_kinematics(robot, q)
                return robot_signed_distance(robot, T, p, 0.0, scale), T, robot_shapes(robot, T, 0.0, scale)

            self._robot_fn = jax.jit(fn)
        n = points.shape[0]
        cap = _CAP_STEP * max(1, -(-n // _CAP_STEP))  # whole steps: few shapes, few compilations
        pad = np.zeros((cap, 3), np.float32)
        pad[:n] = points
        sdf, T, shapes = jax.device_get(self._robot_fn(self.robot, jnp.asarray(joints, jnp.float32), pad,
                                                       jnp.asarray(self.scale, jnp.float32)))
        return sdf[:n], T, shapes

    def _cloud(self, frame, output, records):
        parts = []
        if getattr(frame, "depth", None) is not None:
            key = (np.shape(frame.depth), np.asarray(frame.intrinsics, np.float32).tobytes())
            if self._rays_key != key:  # the cameras' rays, once per rig
                self._rays_key = key
                self._rays = _rays(np.asarray(frame.depth)[:, ::self.stride, ::self.stride].shape, frame.intrinsics,
                                   self.stride)
            parts.append(_deproject_strided(frame.depth, frame.intrinsics, frame.extrinsics,
                                            getattr(frame, "camera_valid", None), self.stride, self._rays))
        if getattr(frame, "points", None) is not None:
            p = np.asarray(frame.points, np.float32)[::self.stride]
            ok = np.all(np.isfinite(p), axis=1)
            if frame.valid is not None:
                ok &= np.asarray(frame.valid, bool)[::self.stride]
            parts.append(p[ok])
        pts = np.concatenate(parts).astype(np.float32) if parts else np.zeros((0, 3), np.float32)
        rgb = np.tile(np.asarray(_OTHER_RGB8, np.uint8), (len(pts), 1))
        _colour_clusters(pts, rgb, output.clusters,
                         {r["cluster"]: r["id"] for r in records if r.get("cluster", -1) >= 0})
        T = shapes = None
        if self.robot is not None and len(pts):
            sdf, T, shapes = self._robot_view(frame.joints, pts)
            rgb[sdf <= self.margin] = _ROBOT_RGB8
        elif self.robot is not None:
            _, T, shapes = self._robot_view(frame.joints, np.zeros((0, 3), np.float32))
        return pts, rgb, T, shapes

    def _send(self, stamp_ns, frame, output, records):
        from foxglove.messages import (
            PackedElementField,
            PackedElementFieldNumericType,
            PointCloud,
            Pose,
            Quaternion,
            Vector3,
        )

        pts, rgb, T, shapes = self._cloud(frame, output, records)
        ts = _timestamp(stamp_ns)
        buf = np.zeros(len(pts), np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"),
                                           ("b", "u1"), ("a", "u1")]))
        buf["x"], buf["y"], buf["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
        buf["r"], buf["g"], buf["b"], buf["a"] = rgb[:, 0], rgb[:, 1], rgb[:, 2], 255
        F32, U8 = PackedElementFieldNumericType.Float32, PackedElementFieldNumericType.Uint8
        fields = [PackedElementField(name=n, offset=o, type=t) for n, o, t in
                  (("x", 0, F32), ("y", 4, F32), ("z", 8, F32), ("red", 12, U8), ("green", 13, U8),
                   ("blue", 14, U8), ("alpha", 15, U8))]
        self._points.log(PointCloud(timestamp=ts, frame_id=self.base_frame,
                                    pose=Pose(position=Vector3(x=0, y=0, z=0), orientation=Quaternion(x=0, y=0, z=0, w=1)),
                                    point_stride=16, fields=fields, data=buf.tobytes()), log_time=stamp_ns)
        if T is not None:
            self._robot_ch.log(_robot_scene(self.robot, T, shapes, ts, self.base_frame), log_time=stamp_ns)
        self._tracks_ch.log(_tracks_scene(records, ts, self.base_frame), log_time=stamp_ns)


# --------------------------------------------------------------------------------------
# Foxglove message builders
# --------------------------------------------------------------------------------------


def _timestamp(stamp_ns):
    from foxglove.messages import Timestamp

    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return Timestamp(sec=sec, nsec=nsec)


def _pose(p, q=(0.0, 0.0, 0.0, 1.0)):
    from foxglove.messages import Pose, Quaternion, Vector3

    return Pose(position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def _color(rgb, a):
    from foxglove.messages import Color

    return Color(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(a))


def _quat_z_to(d):
    """Quaternion rotating +z onto direction ``d`` (cylinder axes)."""
    from .io.markers import _quat_x_to

    # rotate +z onto +x first (-90 deg about y), then +x onto d
    qx = _quat_x_to(d)
    qy = np.array([0.0, np.sin(np.pi / 4), 0.0, np.cos(np.pi / 4)])  # +z -> +x: +90 deg about y
    x1, y1, z1, w1 = qx
    x2, y2, z2, w2 = qy
    return np.array([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])


def _robot_scene(robot, T, shapes, ts, frame_id):
    from foxglove.messages import (
        CubePrimitive,
        CylinderPrimitive,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        SceneEntity,
        SceneUpdate,
        SpherePrimitive,
        Vector3,
    )

    from .io.ros2 import matrix_to_quat

    col = _color(ROBOT_RGBA[:3], 0.5)
    cubes = [CubePrimitive(pose=_pose(c, matrix_to_quat(R)), size=Vector3(x=float(2 * h[0]), y=float(2 * h[1]),
                                                                          z=float(2 * h[2])), color=col)
             for c, R, h in zip(shapes.box_center, shapes.box_rotation, shapes.box_half)]
    cyl = []
    for a, b, r in list(zip(shapes.cylinder_a, shapes.cylinder_b, shapes.cylinder_radius)) + \
            list(zip(shapes.capsule_a, shapes.capsule_b, shapes.capsule_radius)):
        ax = np.asarray(b, np.float64) - np.asarray(a, np.float64)
        cyl.append(CylinderPrimitive(pose=_pose((np.asarray(a) + np.asarray(b)) / 2, _quat_z_to(ax)),
                                     size=Vector3(x=float(2 * r), y=float(2 * r), z=float(np.linalg.norm(ax))),
                                     bottom_scale=1.0, top_scale=1.0, color=col))
    spheres = [SpherePrimitive(pose=_pose(c), size=Vector3(x=float(2 * r), y=float(2 * r), z=float(2 * r)), color=col)
               for c, r in zip(shapes.sphere_center, shapes.sphere_radius)]
    origins = np.asarray(T)[:, :3, 3]
    seg = []
    for child, parent in enumerate(robot.parent):
        if parent >= 0:
            seg += [Point3(x=float(v[0]), y=float(v[1]), z=float(v[2])) for v in (origins[parent], origins[child])]
    lines = [LinePrimitive(type=LinePrimitiveLineType.LineList, pose=_pose((0, 0, 0)), thickness=4.0,
                           scale_invariant=True, points=seg, color=_color((1.0, 1.0, 1.0), 1.0))] if seg else []
    ent = SceneEntity(timestamp=ts, frame_id=frame_id, id="robot", cubes=cubes, cylinders=cyl, spheres=spheres,
                      lines=lines)
    return SceneUpdate(entities=[ent])


def _tracks_scene(records, ts, frame_id):
    from foxglove.messages import (
        ArrowPrimitive,
        CubePrimitive,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        SceneEntity,
        SceneEntityDeletion,
        SceneEntityDeletionType,
        SceneUpdate,
        SpherePrimitive,
        TextPrimitive,
        Vector3,
    )

    from .io.markers import COASTING_RGB, PALETTE, _quat_x_to

    ents = []
    for r in records:
        tid = r["id"]
        coasting = r["status"] == "coasting"
        rgb = COASTING_RGB if coasting else PALETTE[tid % len(PALETTE)]
        p = np.asarray(r["position"], np.float64)
        diam = max((6.0 * r["volume"] / np.pi) ** (1 / 3), 0.03)
        e = dict(spheres=[SpherePrimitive(pose=_pose(p), size=Vector3(x=diam, y=diam, z=diam),
                                          color=_color(rgb, 0.35 if coasting else 0.8))])
        if r.get("extent") is not None:
            lo, hi = p + r["extent"][0], p + r["extent"][1]
            sz = np.maximum(hi - lo, 1e-3)
            e["cubes"] = [CubePrimitive(pose=_pose((lo + hi) / 2), size=Vector3(x=sz[0], y=sz[1], z=sz[2]),
                                        color=_color(rgb, 0.2))]
        v = np.asarray(r["velocity"], np.float64)
        speed = float(np.linalg.norm(v))
        if r["velocity_valid"] and speed > 1e-6:
            e["arrows"] = [ArrowPrimitive(pose=_pose(p, _quat_x_to(v)), shaft_length=speed * 0.5, shaft_diameter=0.01,
                                          head_length=0.04, head_diameter=0.03, color=_color(rgb, 1.0))]
        dist = r.get("min_robot_distance")
        text = f"{tid}  {speed:.2f} m/s" + ("" if dist is None else f"  {dist:.2f} m") + \
            (f" ({r['nearest_link']})" if r.get("nearest_link") else "") + ("  coasting" if coasting else "")
        e["texts"] = [TextPrimitive(pose=_pose(p + [0.0, 0.0, diam / 2 + 0.06]), billboard=True, font_size=14.0,
                                    scale_invariant=True, color=_color((1, 1, 1), 1), text=text)]
        if r.get("closest_point_object") is not None:
            e["lines"] = [LinePrimitive(type=LinePrimitiveLineType.LineList, pose=_pose((0, 0, 0)), thickness=2.0,
                                        scale_invariant=True,
                                        points=[Point3(x=float(a[0]), y=float(a[1]), z=float(a[2]))
                                                for a in (r["closest_point_object"], r["closest_point_robot"])],
                                        color=_color((1.0, 0.2, 0.2), 0.9))]
        ents.append(SceneEntity(timestamp=ts, frame_id=frame_id, id=f"track/{tid}",
                                metadata=[], **e))
    return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.All, id="")],
                       entities=ents)


# --------------------------------------------------------------------------------------
# Cost of the live view (``jaxtrack bench --live``)
# --------------------------------------------------------------------------------------


class _DrainClient:
    """A loopback WebSocket client that subscribes to the live topics and reads (and
    discards) every message in a thread, as a viewer would."""

    def __init__(self, port: int):
        import json

        from websockets.sync.client import connect

        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                          max_size=None, legacy=True)
        chans = {}
        end = time.monotonic() + 10.0
        while len(chans) < len(TOPICS) and time.monotonic() < end:
            msg = self.ws.recv(timeout=10.0)
            if isinstance(msg, str):
                obj = json.loads(msg)
                if obj.get("op") == "advertise":
                    chans.update({c["topic"]: c["id"] for c in obj["channels"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i + 1, "channelId": chans[t]} for i, t in enumerate(TOPICS) if t in chans]}))
        self.received = 0
        self._t = threading.Thread(target=self._drain, daemon=True)
        self._t.start()

    def _drain(self):
        try:
            for msg in self.ws:
                if isinstance(msg, bytes):
                    self.received += 1
        except Exception:  # noqa: BLE001 - closed
            pass

    def close(self):
        self.ws.close()
        self._t.join(timeout=5)


def bench_live(rec, config, params, robot, n_frames: int = 200, block: int = 20) -> dict:
    """Per-frame cost of ``--live`` in the ``jaxtrack track`` loop, in one process on the
    same frames: ``plain`` (step, copy to host, track records), ``live, no client`` (+
    ``LiveView.publish`` with nobody connected) and ``live, client`` (+ a loopback viewer
    subscribed to every topic, so the worker thread builds and sends every frame it gets).

    This machine's speed drifts by more than the cost measured, so the client's cost is
    paired: with the viewer connected throughout, blocks of ``block`` frames alternate
    between publishing and not publishing (the worker idles), ``n_frames`` frames of each;
    ``overhead_client_ms`` is the median loop time of the publishing blocks minus that of
    the idle ones (``client_idle_ms``), the first two frames of each block left out. The
    no-client cost is the median of ``no client`` minus the median of ``plain`` (two runs
    of ``n_frames`` each, before the viewer connects). ``worker_send_ms``: the worker's own
    ms per sent frame."""
    import jax

    from .io.markers import step_records
    from .pipeline import Tracker

    cfg = config.replace(num_cameras=rec.depth.shape[1], image_height=rec.depth.shape[2],
                         image_width=rec.depth.shape[3])
    tracker = Tracker(cfg, params, robot)
    frames = [jax.tree_util.tree_map(np.asarray, rec.frame(i)) for i in range(min(n_frames, len(rec)))]
    names = tuple(robot.link_names) if robot is not None else ()
    view = LiveView(robot, port=0, margin=float(params.get("robot_margin")), scale=np.asarray(params.get("robot_scale")))
    tracker.step(tracker.init(), frames[0])  # compile
    state = [tracker.init()]
    period_ns = float(np.median(np.diff(rec.stamps))) * 1e9 if len(rec) > 1 else 1e9 / 45.0  # frames cycle on

    def one(i, publish):
        fr = frames[i % len(frames)]
        t0 = time.perf_counter()
        state[0], out = tracker.step(state[0], fr)
        host, hs = jax.device_get((out, state[0]))
        records = step_records(host, hs, names)
        if publish:
            view.publish(rec.start_ns + int(i * period_ns), fr, host, records)
        return (time.perf_counter() - t0) * 1e3

    def loop(publish):
        state[0] = tracker.init()
        ms = [one(i, publish) for i in range(len(frames))]
        return float(np.median(ms[2:])), float(np.percentile(ms[2:], 99))

    try:
        res = {"frames": len(frames), "block": int(block)}
        res["plain_ms"], res["plain_p99_ms"] = loop(False)
        res["no_client_ms"], res["no_client_p99_ms"] = loop(True)
        client = _DrainClient(view.port)
        t_end = time.monotonic() + 5.0
        while view.clients < len(TOPICS) and time.monotonic() < t_end:
            time.sleep(0.01)
        one(0, True)  # warm the worker (its jitted robot view)
        view.flush(120.0)
        view.send_s.clear()
        view.published = view.dropped = 0
        on, off = [], []
        state[0] = tracker.init()
        for b in range(2 * -(-len(frames) // block)):
            publish = b % 2 == 0
            ms = [one(b * block + i, publish) for i in range(block)]
            (on if publish else off).extend(ms[2:])
        view.flush()
        client.close()
        res["client_ms"], res["client_p99_ms"] = float(np.median(on)), float(np.percentile(on, 99))
        res["client_idle_ms"] = float(np.median(off))
        res["overhead_no_client_ms"] = res["no_client_ms"] - res["plain_ms"]
        res["overhead_client_ms"] = res["client_ms"] - res["client_idle_ms"]
        res["worker_send_ms"] = float(np.median(view.send_s) * 1e3) if view.send_s else None
        res["sent"], res["dropped"], res["client_messages"] = view.published, view.dropped, client.received
    finally:
        view.close()
    return res
