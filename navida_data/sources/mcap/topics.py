"""What the topics of a robot log hold: which are images and poses, and how to read them.

Topics are recognised by schema name (:data:`IMAGE_SCHEMAS`, :data:`POSE_SCHEMAS`). Poses are
converted from ROS's z-up frame (x forward, y left, z up; yaw about +z) to the project's
Habitat convention (y up, yaw about +y, facing ``(-sin yaw, 0, -cos yaw)``) by
:func:`ros_to_habitat`, the one place that does it.
"""

from __future__ import annotations

import base64
import math
from typing import Any

import numpy as np

from navida_data.core.actions import wrap_angle
from navida_data.lazy import lazy
from navida_data.sources.mcap.decode import field, stamp_ns

cv2 = lazy("cv2")  # OpenCV loads on first use: importing this module (for options, --help) does not

IMAGE_SCHEMAS = {
    "sensor_msgs/msg/CompressedImage": "ros_compressed",
    "sensor_msgs/msg/Image": "ros_raw",
    "foxglove.CompressedImage": "foxglove_compressed",
    "foxglove_msgs/msg/CompressedImage": "foxglove_compressed",
}
POSE_SCHEMAS = {
    "nav_msgs/msg/Odometry": "odometry",
    "geometry_msgs/msg/PoseStamped": "pose_stamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped": "pose_with_covariance",
    "foxglove.PoseInFrame": "pose_in_frame",
    "tf2_msgs/msg/TFMessage": "tf",
}
POSE_PREFERENCE = ("odometry", "pose_stamped", "pose_with_covariance", "pose_in_frame", "tf", "planar_json")
"""Several pose candidates: the first kind here wins (odometry first); then the most messages."""
INSTRUCTION_SCHEMAS = ("std_msgs/msg/String",)
RAW_ENCODINGS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}
JPEG_QUALITY = 95
"""Raw images are encoded to JPEG once, at this quality."""
TF_ROOT = "odom"
TF_CHILDREN = ("base_link", "base_footprint")


def ros_to_habitat(x: float, y: float, z: float, yaw: float) -> tuple[float, float, float, float]:
    """A ROS pose (z up, yaw about +z from +x) as a Habitat pose (y up, yaw about +y).

    Habitat ``x = -y_ros``, ``y = z_ros``, ``z = -x_ros``: a proper rotation, so a robot facing
    ROS +x (yaw 0) faces Habitat -z (yaw 0), and counter-clockwise seen from above is positive in
    both; the yaw is unchanged (wrapped to [-pi, pi)).
    """
    return -y, z, -x, wrap_angle(yaw)


def quaternion_yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw about +z of a ROS (z-up) quaternion."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def _pose_of(p: Any) -> tuple[float, float, float, float] | None:
    """(x, y, z, yaw) of a ROS/Foxglove ``Pose`` (position + orientation)."""
    pos, q = field(p, "position"), field(p, "orientation")
    if pos is None or q is None:
        return None
    vals = [field(pos, "x"), field(pos, "y"), field(pos, "z", 0.0)]
    quat = [field(q, "x", 0.0), field(q, "y", 0.0), field(q, "z", 0.0), field(q, "w", 1.0)]
    if any(v is None for v in vals):
        return None
    q = [float(v) for v in quat]
    # a non-finite orientation has no yaw (atan2 would make one up from infinities)
    yaw = quaternion_yaw(*q) if all(math.isfinite(v) for v in q) else math.nan
    return float(vals[0]), float(vals[1]), float(vals[2]), yaw


def pose_sample(kind: str, msg: Any, fields: tuple[str, str, str] | None = None
                ) -> tuple[int | None, tuple[float, float, float, float]] | None:
    """(header stamp or None, ROS (x, y, z, yaw)) of one pose message of ``kind`` (not ``tf``)."""
    if kind == "odometry":
        return stamp_ns(field(msg, "header.stamp")), _pose_of(field(msg, "pose.pose")) or _bad()
    if kind == "pose_stamped":
        return stamp_ns(field(msg, "header.stamp")), _pose_of(field(msg, "pose")) or _bad()
    if kind == "pose_with_covariance":
        return stamp_ns(field(msg, "header.stamp")), _pose_of(field(msg, "pose.pose")) or _bad()
    if kind == "pose_in_frame":
        return stamp_ns(field(msg, "timestamp")), _pose_of(field(msg, "pose")) or _bad()
    if kind == "planar_json":
        assert fields is not None
        vals = [field(msg, f) for f in fields]
        if any(not isinstance(v, (int, float)) or isinstance(v, bool) for v in vals):
            return None
        t = stamp_ns(field(msg, "timestamp", field(msg, "header.stamp")))
        return t, (float(vals[0]), float(vals[1]), 0.0, float(vals[2]))
    raise ValueError(kind)


def _bad() -> tuple[float, float, float, float]:
    raise ValueError("message has no pose (position and orientation)")


def has_planar_fields(msg: Any, fields: tuple[str, str, str]) -> bool:
    return isinstance(msg, dict) and all(isinstance(field(msg, f), (int, float)) for f in fields)


class TFChain:
    """Composes ``odom -> ... -> base_link`` from TF edges (dynamic and static) as they arrive."""

    def __init__(self, root: str = TF_ROOT, children: tuple[str, ...] = TF_CHILDREN) -> None:
        self.root, self.children = root, children
        self.edges: dict[str, tuple[str, np.ndarray]] = {}  # child -> (parent, 4x4)

    def add(self, msg: Any) -> list[tuple[int | None, tuple[float, float, float, float]]]:
        """Add a TFMessage's transforms; the poses of the chain's end at each dynamic update."""
        out = []
        for tr in field(msg, "transforms") or []:
            parent = str(field(tr, "header.frame_id", "")).lstrip("/")
            child = str(field(tr, "child_frame_id", "")).lstrip("/")
            t, q = field(tr, "transform.translation"), field(tr, "transform.rotation")
            if not parent or not child or t is None or q is None:
                continue
            self.edges[child] = (parent, _matrix(float(t.x), float(t.y), float(t.z),
                                                 float(q.x), float(q.y), float(q.z), float(q.w)))
            pose = self.pose()
            if pose is not None and self._on_chain(child):
                out.append((stamp_ns(field(tr, "header.stamp")), pose))
        return out

    def _end(self) -> str | None:
        for c in self.children:
            if c in self.edges:
                return c
        return None

    def _on_chain(self, frame: str) -> bool:
        cur = self._end()
        while cur is not None and cur != self.root:
            if cur == frame:
                return True
            cur = self.edges[cur][0] if cur in self.edges else None
        return False

    def pose(self) -> tuple[float, float, float, float] | None:
        cur = self._end()
        m = np.eye(4)
        seen = 0
        while cur is not None and cur != self.root and seen < 32:
            if cur not in self.edges:
                return None
            parent, e = self.edges[cur]
            m = e @ m
            cur, seen = parent, seen + 1
        if cur != self.root:
            return None
        return float(m[0, 3]), float(m[1, 3]), float(m[2, 3]), math.atan2(m[1, 0], m[0, 0])


def _matrix(x: float, y: float, z: float, qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw) or 1.0
    qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
    return np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw), x],
        [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw), y],
        [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy), z],
        [0, 0, 0, 1]])


def image_stamp(kind: str, msg: Any) -> int | None:
    return stamp_ns(field(msg, "timestamp" if kind == "foxglove_compressed" else "header.stamp"))


def image_bytes(kind: str, msg: Any, quality: int = JPEG_QUALITY) -> bytes:
    """Encoded image bytes (JPEG or PNG) of one image message; raw images are encoded to JPEG.
    ``ValueError`` with the reason when the message is not a usable image."""
    if kind in ("ros_compressed", "foxglove_compressed"):
        data = field(msg, "data")
        if isinstance(data, str):  # Foxglove JSON: base64
            try:
                return base64.b64decode(data, validate=True)
            except ValueError as e:
                raise ValueError(f"image data is not valid base64: {e}") from e
        if data is None:
            raise ValueError("image message has no data")
        return bytes(data) if not isinstance(data, np.ndarray) else data.tobytes()
    if kind == "ros_raw":
        return encode_raw(int(field(msg, "height")), int(field(msg, "width")), str(field(msg, "encoding")),
                          int(field(msg, "step")), field(msg, "data"), quality)
    raise ValueError(kind)


def encode_raw(height: int, width: int, encoding: str, step: int, data: Any, quality: int = JPEG_QUALITY) -> bytes:
    """A ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8; rows ``step`` bytes apart) as JPEG."""
    ch = RAW_ENCODINGS.get(encoding.lower())
    if ch is None:
        raise ValueError(f"raw image encoding {encoding!r} is not read (read: {', '.join(RAW_ENCODINGS)})")
    if height <= 0 or width <= 0 or step < width * ch:
        raise ValueError(f"raw image {width}x{height} {encoding} with step {step} (< width x {ch})")
    buf = np.frombuffer(bytes(data) if not isinstance(data, np.ndarray) else data.tobytes(), np.uint8)
    if len(buf) < step * (height - 1) + width * ch:
        raise ValueError(f"raw image data has {len(buf)} bytes, {width}x{height} {encoding} with step {step} "
                         f"needs {step * height}")
    if len(buf) < step * height:
        buf = np.concatenate([buf, np.zeros(step * height - len(buf), np.uint8)])
    rows = buf[:step * height].reshape(height, step)[:, :width * ch]
    img: np.ndarray = rows.reshape(height, width, ch) if ch > 1 else rows.reshape(height, width)
    enc = encoding.lower()
    if enc == "rgb8":
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    elif enc == "rgba8":
        img = cv2.cvtColor(img, cv2.COLOR_RGBA2BGR)
    elif enc == "bgra8":
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    ok, out = cv2.imencode(".jpg", np.ascontiguousarray(img), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise ValueError("JPEG encoding failed")
    return out.tobytes()


def instruction_text(msg: Any) -> str | None:
    for k in ("data", "text", "instruction"):
        v = field(msg, k)
        if isinstance(v, str) and v.strip():
            return v.strip()
    return None
