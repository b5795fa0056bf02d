"""ROS 2 message layouts and a small CDR codec for the message types jaxtrack reads and writes.

Hot types (``sensor_msgs/msg/Image``, ``sensor_msgs/msg/PointCloud2``) and the small ones it
always needs (``CameraInfo``, ``JointState``, ``tf2_msgs/msg/TFMessage``) are parsed directly
from the raw CDR bytes: scalar fields with ``struct``, bulk data as zero-copy
``numpy.frombuffer`` views. Measured on this project's 2-core CPU (loaded; best of 5,
per message): CameraInfo 25 us vs 115 us with mcap-ros2-support's pure-Python dynamic
decoder, JointState 40 vs 69 us, a 224x171 16UC1 Image decoded *and* converted to float32
metres 78 vs 111 us (the conversion dominates). The dynamic decoder stays the generic
fallback (``decode_generic``) for encapsulations this parser does not handle
(parameter-list CDR) and for other message types.

CDR (OMG XCDR1, what ROS 2's rmw implementations write): a 4-byte encapsulation header
(``00 01`` little-endian, ``00 00`` big-endian), then fields aligned to their own size
(8 for float64) relative to the end of the header; strings are a uint32 length including the
terminating NUL, sequences a uint32 count. XCDR2 plain encapsulations (``00 07`` / ``00 06``)
align 8-byte types to 4 only; both are read here.

Shapes: an Image is H x W pixels; a PointCloud2 holds ``height * width`` points.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .errors import MessageDecodeError

__all__ = [
    "IMAGE", "CAMERA_INFO", "JOINT_STATE", "TF_MESSAGE", "POINT_CLOUD2",
    "MESSAGE_DEFINITIONS",
    "ImageMsg", "CameraInfoMsg", "JointStateMsg", "TransformMsg", "PointCloud2Msg",
    "decode_image", "decode_camera_info", "decode_joint_state", "decode_tf", "decode_pointcloud2",
    "decode", "decode_generic",
    "encode_image", "encode_camera_info", "encode_joint_state", "encode_tf", "encode_pointcloud2",
    "depth_image", "depth_to_16uc1", "cloud_xyz",
    "quat_to_matrix", "matrix_to_quat", "transform_matrix",
]

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
JOINT_STATE = "sensor_msgs/msg/JointState"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"

# --------------------------------------------------------------------------------------
# Message definitions (ros2msg schema text, as rosbag2 stores them in MCAP)
# --------------------------------------------------------------------------------------

_SEP = "=" * 80 + "\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"


def _definition(main: str, *deps: str) -> str:
    return main + "".join(_SEP + d for d in deps)


MESSAGE_DEFINITIONS = {
    IMAGE: _definition(
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
        "uint8 is_bigendian\nuint32 step\nuint8[] data\n", _HEADER, _TIME),
    CAMERA_INFO: _definition(
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
        "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
        "uint32 binning_y\nsensor_msgs/RegionOfInterest roi\n", _HEADER, _TIME,
        "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\n"
        "uint32 width\nbool do_rectify\n"),
    JOINT_STATE: _definition(
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
        "float64[] effort\n", _HEADER, _TIME),
    TF_MESSAGE: _definition(
        "geometry_msgs/TransformStamped[] transforms\n",
        "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/Transform transform\n", _HEADER, _TIME,
        "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\n"
        "geometry_msgs/Quaternion rotation\n",
        "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n",
        "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"),
    POINT_CLOUD2: _definition(
        "std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\n"
        "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
        _HEADER, _TIME,
        "MSG: sensor_msgs/PointField\nuint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\n"
        "uint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\n"
        "uint32 offset\nuint8 datatype\nuint32 count\n"),
}

# PointField datatype -> numpy type character
POINT_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}

# --------------------------------------------------------------------------------------
# Decoded messages
# --------------------------------------------------------------------------------------


@dataclass
class ImageMsg:
    stamp_ns: int
    frame_id: str
    height: int
    width: int
    encoding: str
    is_bigendian: bool
    step: int
    data: memoryview


@dataclass
class CameraInfoMsg:
    stamp_ns: int
    frame_id: str
    height: int
    width: int
    k: np.ndarray  # (9,) row-major 3x3

    @property
    def intrinsics(self) -> np.ndarray:
        """(4,) float64 [fx, fy, cx, cy]."""
        return np.array([self.k[0], self.k[4], self.k[2], self.k[5]], np.float64)


@dataclass
class JointStateMsg:
    stamp_ns: int
    names: tuple
    position: np.ndarray  # (n,) float64


@dataclass
class TransformMsg:
    stamp_ns: int
    parent: str
    child: str
    translation: np.ndarray  # (3,)
    rotation: np.ndarray  # (4,) quaternion x, y, z, w


@dataclass
class PointCloud2Msg:
    stamp_ns: int
    frame_id: str
    height: int
    width: int
    fields: list  # [(name, offset, datatype, count)]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: memoryview
    is_dense: bool


# --------------------------------------------------------------------------------------
# CDR reading
# --------------------------------------------------------------------------------------


class _Reader:
    """Cursor over one CDR payload. Offsets are relative to the end of the 4-byte header."""

    __slots__ = ("buf", "pos", "end", "e", "a8", "_u32")

    def __init__(self, data):
        buf = memoryview(data)
        if buf.ndim != 1 or buf.itemsize != 1:
            buf = buf.cast("B")
        if len(buf) < 4:
            raise MessageDecodeError(f"CDR payload of {len(buf)} bytes is shorter than its 4-byte header")
        kind = buf[1]
        if buf[0] != 0 or kind not in (0, 1, 6, 7):
            raise MessageDecodeError(
                f"unsupported CDR encapsulation {bytes(buf[:2]).hex()} (expected 0001/0000 plain CDR)")
        self.buf = buf[4:]
        self.pos = 0
        self.end = len(self.buf)
        self.e = "<" if kind & 1 else ">"
        self.a8 = 8 if kind < 2 else 4
        self._u32 = struct.Struct(self.e + "I")

    def _need(self, n):
        if self.pos + n > self.end:
            raise MessageDecodeError(
                f"CDR payload ends early: needs {self.pos + n} bytes, has {self.end}")

    def align(self, n):
        self.pos += (-self.pos) % n

    def u8(self) -> int:
        self._need(1)
        v = self.buf[self.pos]
        self.pos += 1
        return v

    def u32(self) -> int:
        self.pos += (-self.pos) % 4
        self._need(4)
        v = self._u32.unpack_from(self.buf, self.pos)[0]
        self.pos += 4
        return v

    def unpack(self, fmt: str, size: int, align: int):
        self.pos += (-self.pos) % min(align, self.a8)
        self._need(size)
        v = struct.unpack_from(self.e + fmt, self.buf, self.pos)
        self.pos += size
        return v

    def string(self) -> str:
        n = self.u32()
        self._need(n)
        s = bytes(self.buf[self.pos:self.pos + max(n - 1, 0)]).decode("utf-8", "replace")
        self.pos += n
        return s

    def bytes_seq(self) -> memoryview:
        n = self.u32()
        self._need(n)
        v = self.buf[self.pos:self.pos + n]
        self.pos += n
        return v

    def f64_array(self, n: int) -> np.ndarray:
        if n == 0:
            return np.zeros(0, np.float64)
        self.pos += (-self.pos) % self.a8
        self._need(8 * n)
        v = np.frombuffer(self.buf, self.e + "f8", n, self.pos).astype(np.float64)
        self.pos += 8 * n
        return v

    def header(self):
        sec, nsec = self.unpack("iI", 8, 4)
        return sec * 1_000_000_000 + nsec, self.string()


def decode_image(data) -> ImageMsg:
    """Raw CDR -> ImageMsg (``data`` is a zero-copy view into ``data``)."""
    r = _Reader(data)
    stamp, frame = r.header()
    h, w = r.unpack("II", 8, 4)
    enc = r.string()
    big = r.u8()
    step = r.u32()
    pix = r.bytes_seq()
    return ImageMsg(stamp, frame, h, w, enc, bool(big), step, pix)


def decode_camera_info(data) -> CameraInfoMsg:
    r = _Reader(data)
    stamp, frame = r.header()
    h, w = r.unpack("II", 8, 4)
    r.string()  # distortion model
    r.f64_array(r.u32())  # d
    k = r.f64_array(9)
    return CameraInfoMsg(stamp, frame, h, w, k)


def decode_joint_state(data) -> JointStateMsg:
    r = _Reader(data)
    stamp, _ = r.header()
    names = tuple(r.string() for _ in range(r.u32()))
    pos = r.f64_array(r.u32())
    return JointStateMsg(stamp, names, pos)


def decode_tf(data) -> list:
    r = _Reader(data)
    out = []
    for _ in range(r.u32()):
        stamp, parent = r.header()
        child = r.string()
        v = r.f64_array(7)
        out.append(TransformMsg(stamp, parent, child, v[:3].copy(), v[3:].copy()))
    return out


def decode_pointcloud2(data) -> PointCloud2Msg:
    r = _Reader(data)
    stamp, frame = r.header()
    h, w = r.unpack("II", 8, 4)
    fields = []
    for _ in range(r.u32()):
        name = r.string()
        off = r.u32()
        dt = r.u8()
        cnt = r.u32()
        fields.append((name, off, dt, cnt))
    big = r.u8()
    point_step = r.u32()
    row_step = r.u32()
    pts = r.bytes_seq()
    dense = r.u8()
    return PointCloud2Msg(stamp, frame, h, w, fields, bool(big), point_step, row_step, pts, bool(dense))


_FAST = {
    IMAGE: decode_image,
    CAMERA_INFO: decode_camera_info,
    JOINT_STATE: decode_joint_state,
    TF_MESSAGE: decode_tf,
    POINT_CLOUD2: decode_pointcloud2,
}

_generic_cache: dict = {}


def decode_generic(schema_name: str, schema_data: bytes, data):
    """Decode with mcap-ros2-support's dynamic (pure-Python) decoder; returns its object."""
    from mcap_ros2._dynamic import generate_dynamic

    key = (schema_name, bytes(schema_data))
    dec = _generic_cache.get(key)
    if dec is None:
        try:
            dec = generate_dynamic(schema_name, bytes(schema_data).decode())[schema_name]
        except Exception as exc:  # noqa: BLE001 - third-party parser errors vary
            raise MessageDecodeError(f"cannot parse the ros2msg schema of {schema_name}: {exc}") from exc
        _generic_cache[key] = dec
    try:
        return dec(bytes(data))
    except Exception as exc:  # noqa: BLE001
        raise MessageDecodeError(f"cannot decode a {schema_name} message: {exc}") from exc


def _stamp(h) -> int:
    return int(h.stamp.sec) * 1_000_000_000 + int(h.stamp.nanosec)


def _from_generic(schema_name: str, m):
    """Dynamic-decoder object -> the dataclasses of this module."""
    if schema_name == IMAGE:
        return ImageMsg(_stamp(m.header), m.header.frame_id, m.height, m.width, m.encoding,
                        bool(m.is_bigendian), m.step, memoryview(bytes(m.data)))
    if schema_name == CAMERA_INFO:
        return CameraInfoMsg(_stamp(m.header), m.header.frame_id, m.height, m.width,
                             np.asarray(m.k, np.float64))
    if schema_name == JOINT_STATE:
        return JointStateMsg(_stamp(m.header), tuple(m.name), np.asarray(m.position, np.float64))
    if schema_name == TF_MESSAGE:
        return [TransformMsg(_stamp(t.header), t.header.frame_id, t.child_frame_id,
                             np.array([t.transform.translation.x, t.transform.translation.y,
                                       t.transform.translation.z]),
                             np.array([t.transform.rotation.x, t.transform.rotation.y,
                                       t.transform.rotation.z, t.transform.rotation.w]))
                for t in m.transforms]
    if schema_name == POINT_CLOUD2:
        return PointCloud2Msg(_stamp(m.header), m.header.frame_id, m.height, m.width,
                              [(f.name, f.offset, f.datatype, f.count) for f in m.fields],
                              bool(m.is_bigendian), m.point_step, m.row_step,
                              memoryview(bytes(m.data)), bool(m.is_dense))
    return m


def decode(schema_name: str, data, schema_data: Optional[bytes] = None, message_encoding: str = "cdr"):
    """Decode one message of a known type (fast path), falling back to the generic decoder.

    Raises:
      MessageDecodeError: wrong message encoding, or bytes that do not parse.
    """
    if message_encoding != "cdr":
        raise MessageDecodeError(
            f"{schema_name} message has message encoding {message_encoding!r}; jaxtrack reads ROS 2 'cdr'")
    fast = _FAST.get(schema_name)
    if fast is not None:
        try:
            return fast(data)
        except MessageDecodeError:
            if not schema_data:
                raise
    if not schema_data:
        raise MessageDecodeError(f"no decoder for {schema_name} and no schema to decode it generically")
    return _from_generic(schema_name, decode_generic(schema_name, schema_data, data))


# --------------------------------------------------------------------------------------
# Payload conversion (numpy, vectorised)
# --------------------------------------------------------------------------------------

_DEPTH_TYPES = {"16UC1": "u2", "mono16": "u2", "32FC1": "f4"}


def depth_image(msg: ImageMsg, scale_16u: float = 0.001, out: Optional[np.ndarray] = None) -> np.ndarray:
    """Depth image -> (H, W) float32 metres (0 = no return for 16UC1).

    ``16UC1``/``mono16`` are millimetres times ``scale_16u``; ``32FC1`` is metres. ``out``
    (H', W') float32 with H' >= H, W' >= W receives the image in its top-left corner.
    """
    t = _DEPTH_TYPES.get(msg.encoding)
    if t is None:
        raise MessageDecodeError(
            f"depth image in frame {msg.frame_id!r} has encoding {msg.encoding!r}; "
            f"supported: {sorted(_DEPTH_TYPES)}")
    bpp = 2 if t == "u2" else 4
    h, w, step = msg.height, msg.width, msg.step
    if step < w * bpp or len(msg.data) < step * h:
        raise MessageDecodeError(
            f"depth image in frame {msg.frame_id!r}: {h}x{w} {msg.encoding} with step {step} "
            f"needs {step * h} bytes, has {len(msg.data)}")
    dt = np.dtype(t).newbyteorder(">" if msg.is_bigendian else "<")
    raw = np.ndarray((h, w), dt, msg.data, 0, (step, bpp))
    if out is None:
        out = np.empty((h, w), np.float32)
        dst = out
    else:
        dst = out[:h, :w]
    if bpp == 2:
        np.multiply(raw, np.float32(scale_16u), out=dst, dtype=np.float32, casting="unsafe")
    else:
        dst[...] = raw
    return out


def depth_to_16uc1(depth: np.ndarray, scale_16u: float = 0.001) -> tuple[np.ndarray, int]:
    """(H, W) metres -> (uint16 units of ``scale_16u``, number of finite > 0 pixels that do not
    fit 1..65535 and became 0 = invalid). NaN/inf/<= 0 become 0."""
    d = np.asarray(depth, np.float32)
    with np.errstate(invalid="ignore"):
        q = np.rint(d / np.float32(scale_16u))
        good = np.isfinite(q) & (q > 0)
        fits = good & (q <= 65535)
    out = np.where(fits, q, 0).astype(np.uint16)
    return out, int(np.count_nonzero(good & ~fits))


def cloud_xyz(msg: PointCloud2Msg) -> tuple[np.ndarray, np.ndarray]:
    """PointCloud2 -> ((height*width, 3) float32 xyz in the message frame, (height*width,) bool
    finite mask). Any field layout: x, y, z of any numeric PointField type at any offset,
    extra fields ignored, row padding (row_step > width*point_step) and big-endian handled."""
    by_name = {f[0]: f for f in msg.fields}
    missing = [c for c in "xyz" if c not in by_name]
    if missing:
        raise MessageDecodeError(
            f"PointCloud2 in frame {msg.frame_id!r} lacks field(s) {missing}; has {[f[0] for f in msg.fields]}")
    order = ">" if msg.is_bigendian else "<"
    fmts = []
    for c in "xyz":
        _, off, dt, _ = by_name[c]
        if dt not in POINT_FIELD_TYPES:
            raise MessageDecodeError(f"PointCloud2 field {c!r} has unknown datatype {dt}")
        fmts.append(order + POINT_FIELD_TYPES[dt])
    offs = [by_name[c][1] for c in "xyz"]
    if msg.point_step < max(o + np.dtype(f).itemsize for o, f in zip(offs, fmts)):
        raise MessageDecodeError(f"PointCloud2 point_step {msg.point_step} is smaller than its x/y/z fields")
    h, w = msg.height, msg.width
    n = h * w
    need = (h - 1) * msg.row_step + w * msg.point_step if n else 0
    if len(msg.data) < need or (h > 1 and msg.row_step < w * msg.point_step):
        raise MessageDecodeError(
            f"PointCloud2 {h}x{w} (point_step {msg.point_step}, row_step {msg.row_step}) needs "
            f"{need} bytes of data, has {len(msg.data)}")
    if n == 0:
        return np.zeros((0, 3), np.float32), np.zeros(0, bool)
    # after the size check: point_step is now bounded by the data (numpy wants a C int)
    dtype = np.dtype({"names": ["x", "y", "z"], "formats": fmts, "offsets": offs, "itemsize": msg.point_step})
    rec = np.ndarray((h, w), dtype, msg.data, 0, (msg.row_step if h > 1 else w * msg.point_step, msg.point_step))
    xyz = np.empty((n, 3), np.float32)
    for i, c in enumerate("xyz"):
        xyz[:, i] = rec[c].reshape(-1)
    finite = np.isfinite(xyz).all(axis=1)
    return xyz, finite


# --------------------------------------------------------------------------------------
# CDR writing
# --------------------------------------------------------------------------------------


class _Writer:
    """Little-endian XCDR1 builder."""

    __slots__ = ("parts", "pos")

    def __init__(self):
        self.parts = [b"\x00\x01\x00\x00"]
        self.pos = 0

    def _put(self, b):
        self.parts.append(b)
        self.pos += len(b)

    def align(self, n):
        pad = (-self.pos) % n
        if pad:
            self._put(b"\x00" * pad)

    def pack(self, fmt: str, align: int, *vals):
        self.align(align)
        self._put(struct.pack("<" + fmt, *vals))

    def string(self, s: str):
        b = s.encode("utf-8") + b"\x00"
        self.pack("I", 4, len(b))
        self._put(b)

    def header(self, stamp_ns: int, frame_id: str):
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        self.pack("iI", 4, sec, nsec)
        self.string(frame_id)

    def f64s(self, values, with_count: bool):
        a = np.ascontiguousarray(values, "<f8").reshape(-1)
        if with_count:
            self.pack("I", 4, a.size)
        if a.size:
            self.align(8)
            self._put(a.tobytes())

    def blob(self, b):
        self.pack("I", 4, len(b))
        self._put(b)

    def done(self) -> bytes:
        return b"".join(self.parts)


def encode_image(stamp_ns: int, frame_id: str, pixels: np.ndarray, encoding: str) -> bytes:
    """(H, W) uint16 (``16UC1``) or float32 (``32FC1``) -> CDR Image, little-endian, no padding."""
    pixels = np.ascontiguousarray(pixels, {"16UC1": "<u2", "mono16": "<u2", "32FC1": "<f4"}[encoding])
    h, w = pixels.shape
    wr = _Writer()
    wr.header(stamp_ns, frame_id)
    wr.pack("II", 4, h, w)
    wr.string(encoding)
    wr.pack("B", 1, 0)
    wr.pack("I", 4, w * pixels.itemsize)
    wr.blob(pixels.tobytes())
    return wr.done()


def encode_camera_info(stamp_ns: int, frame_id: str, height: int, width: int, intrinsics) -> bytes:
    """Pinhole CameraInfo with no distortion from (4,) [fx, fy, cx, cy]."""
    fx, fy, cx, cy = [float(v) for v in intrinsics]
    wr = _Writer()
    wr.header(stamp_ns, frame_id)
    wr.pack("II", 4, int(height), int(width))
    wr.string("plumb_bob")
    wr.f64s(np.zeros(5), True)
    wr.f64s([fx, 0, cx, 0, fy, cy, 0, 0, 1], False)
    wr.f64s(np.eye(3), False)
    wr.f64s([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], False)
    wr.pack("IIIIIIB", 4, 0, 0, 0, 0, 0, 0, 0)
    return wr.done()


def encode_joint_state(stamp_ns: int, names, position, frame_id: str = "") -> bytes:
    wr = _Writer()
    wr.header(stamp_ns, frame_id)
    wr.pack("I", 4, len(names))
    for n in names:
        wr.string(str(n))
    wr.f64s(position, True)
    wr.f64s([], True)
    wr.f64s([], True)
    return wr.done()


def encode_tf(transforms) -> bytes:
    """transforms: iterable of TransformMsg."""
    transforms = list(transforms)
    wr = _Writer()
    wr.pack("I", 4, len(transforms))
    for t in transforms:
        wr.header(t.stamp_ns, t.parent)
        wr.string(t.child)
        wr.f64s(np.concatenate([np.asarray(t.translation, np.float64).reshape(3),
                                np.asarray(t.rotation, np.float64).reshape(4)]), False)
    return wr.done()


def encode_pointcloud2(stamp_ns: int, frame_id: str, xyz: np.ndarray) -> bytes:
    """(N, 3) float32 -> unorganized PointCloud2 with fields x, y, z (point_step 12)."""
    xyz = np.ascontiguousarray(xyz, "<f4").reshape(-1, 3)
    n = xyz.shape[0]
    wr = _Writer()
    wr.header(stamp_ns, frame_id)
    wr.pack("II", 4, 1, n)
    wr.pack("I", 4, 3)
    for i, c in enumerate("xyz"):
        wr.string(c)
        wr.pack("I", 4, 4 * i)
        wr.pack("B", 1, 7)
        wr.pack("I", 4, 1)
    wr.pack("B", 1, 0)
    wr.pack("II", 4, 12, 12 * n)
    wr.blob(xyz.tobytes())
    wr.pack("B", 1, int(bool(np.isfinite(xyz).all())))
    return wr.done()


# --------------------------------------------------------------------------------------
# Rigid transforms
# --------------------------------------------------------------------------------------


def quat_to_matrix(q) -> np.ndarray:
    """(4,) quaternion x, y, z, w (normalised here) -> (3, 3) rotation."""
    x, y, z, w = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(r) -> np.ndarray:
    """(3, 3) rotation -> (4,) quaternion x, y, z, w with w >= 0 (Shepperd's method)."""
    r = np.asarray(r, np.float64)
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0, 0.0, 0.0, (r[k, j] - r[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (r[j, i] + r[i, j]) / s
        q[k] = (r[k, i] + r[i, k]) / s
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def transform_matrix(translation, rotation) -> np.ndarray:
    """(3,) translation + (4,) quaternion xyzw -> (4, 4) float64 parent-from-child transform."""
    t = np.eye(4)
    t[:3, :3] = quat_to_matrix(rotation)
    t[:3, 3] = np.asarray(translation, np.float64)
    return t
