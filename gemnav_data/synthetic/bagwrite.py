"""Writers for recordings: ROS1 bags, ROS2 bag folders, plain MCAP, and image folders.

Used by the tests and by ``gemnav-data synth``. Every format is written with the library a
real recorder's output would be read with, so the readers in :mod:`gemnav_data.bags` are
tested against real headers, chunking and message definitions:

- ``ros1``: ``rosbags.rosbag1.Writer``, ROS1 serialisation, message definitions stored per
  connection (``compression`` ``"lz4"`` or ``"bz2"`` compresses the chunks).
- ``ros2-sqlite3`` / ``ros2-mcap``: ``rosbags.rosbag2.Writer`` (format version 9), CDR
  (``compression="zstd"`` compresses each message).
- ``mcap-ros1`` / ``mcap-ros2``: one ``.mcap`` file written with the ``mcap`` library, profile
  ``ros1`` (``ros1msg`` schemas, ROS1 bytes) or ``ros2`` (``ros2msg`` schemas, CDR)
  (``compression`` ``"zstd"`` or ``"lz4"`` compresses the chunks).

Image folder format (read by :mod:`gemnav_data.bags` too)::

    <folder>/poses.csv | poses.parquet     one row per sample, any row order
    <folder>/images/000000.jpg ...         JPEG files (any names; the table says which)

Table columns: ``stamp_ns`` (int64, capture time), position ``x_m``, ``y_m``, ``z_m``
(``z_m`` optional, 0 when absent), orientation either ``qx``, ``qy``, ``qz``, ``qw`` or
``roll_rad``, ``pitch_rad``, ``yaw_rad`` (roll and pitch optional), and ``image`` (path
relative to the folder). Every row is a pose sample (an empty pose cell reads as NaN); a row
whose ``image`` is non-empty is also an image taken at ``stamp_ns``.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd

from gemnav_data.errors import GemNavDataError
from gemnav_data.geometry import quat_to_rpy

Format = Literal["ros1", "ros2-sqlite3", "ros2-mcap", "mcap-ros1", "mcap-ros2"]
PoseType = Literal["odometry", "pose_stamped", "pose_cov"]
FORMATS: tuple[str, ...] = ("ros1", "ros2-sqlite3", "ros2-mcap", "mcap-ros1", "mcap-ros2")

POSE_MSGTYPES: dict[str, str] = {
    "odometry": "nav_msgs/msg/Odometry",
    "pose_stamped": "geometry_msgs/msg/PoseStamped",
    "pose_cov": "geometry_msgs/msg/PoseWithCovarianceStamped",
}
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
RAW_IMAGE = "sensor_msgs/msg/Image"


@dataclass(frozen=True)
class PoseSample:
    """One pose message: receive (bag) time, header stamp, position (m), unit quaternion."""

    recv_ns: int
    stamp_ns: int
    xyz_m: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]


@dataclass(frozen=True)
class ImageSample:
    """One image message: JPEG bytes (CompressedImage) or an HxWx3 bgr / HxW mono uint8 array."""

    recv_ns: int
    stamp_ns: int
    data: bytes | np.ndarray


@dataclass(frozen=True)
class FolderSample:
    """One row of an image folder's pose table; ``jpeg`` None makes a pose-only row."""

    stamp_ns: int
    xyz_m: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]
    jpeg: bytes | None = None


class _Messages:
    """Builds typed messages for one typestore (ROS1 Noetic or ROS2 Humble)."""

    def __init__(self, ros1: bool) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = ros1
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        self.t = self.store.types
        self._seq: dict[str, itertools.count[int]] = {}

    def header(self, topic: str, stamp_ns: int, frame_id: str) -> Any:
        stamp = self.t["builtin_interfaces/msg/Time"](
            sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)
        )
        if self.ros1:  # ROS1 headers carry a per-publisher sequence number
            seq = next(self._seq.setdefault(topic, itertools.count()))
            return self.t["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame_id)
        return self.t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def pose(self, topic: str, s: PoseSample, pose_type: str, frame_id: str) -> Any:
        t = self.t
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](*map(float, s.xyz_m)),
            orientation=t["geometry_msgs/msg/Quaternion"](*map(float, s.quat_xyzw)),
        )
        header = self.header(topic, s.stamp_ns, frame_id)
        if pose_type == "pose_stamped":
            return t["geometry_msgs/msg/PoseStamped"](header=header, pose=pose)
        cov = t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))
        if pose_type == "pose_cov":
            return t["geometry_msgs/msg/PoseWithCovarianceStamped"](header=header, pose=cov)
        vec = t["geometry_msgs/msg/Vector3"]
        twist = t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](
                linear=vec(0.0, 0.0, 0.0), angular=vec(0.0, 0.0, 0.0)
            ),
            covariance=np.zeros(36),
        )
        return t["nav_msgs/msg/Odometry"](
            header=header, child_frame_id="base_link", pose=cov, twist=twist
        )

    def image(self, topic: str, s: ImageSample, raw: bool) -> Any:
        header = self.header(topic, s.stamp_ns, "camera")
        if not raw:
            if not isinstance(s.data, bytes | bytearray):
                raise GemNavDataError(
                    f"topic {topic}: CompressedImage needs JPEG bytes, "
                    f"got {type(s.data).__name__}; pass raw_images=True to write sensor_msgs/Image"
                )
            data = np.frombuffer(bytes(s.data), dtype=np.uint8)
            return self.t[COMPRESSED_IMAGE](header=header, format="jpeg", data=data)
        arr = np.ascontiguousarray(s.data)
        if arr.dtype != np.uint8 or arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] != 3):
            raise GemNavDataError(
                f"topic {topic}: raw image must be HxWx3 (bgr) or HxW (mono) uint8, "
                f"got shape {arr.shape} dtype {arr.dtype}"
            )
        h, w = arr.shape[:2]
        enc = "bgr8" if arr.ndim == 3 else "mono8"
        return self.t[RAW_IMAGE](
            header=header,
            height=h,
            width=w,
            encoding=enc,
            is_bigendian=0,
            step=w * (3 if arr.ndim == 3 else 1),
            data=arr.reshape(-1),
        )

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        if self.ros1:
            return bytes(self.store.serialize_ros1(msg, msgtype))
        return bytes(self.store.serialize_cdr(msg, msgtype))

    def msgdef(self, msgtype: str) -> str:
        return self.store.generate_msgdef(msgtype, ros_version=1 if self.ros1 else 2)[0]


class _Sink:
    """One output file/folder; ``add`` registers a topic, ``write`` appends serialised bytes."""

    def __init__(self, path: Path, fmt: str, msgs: _Messages, compression: str | None) -> None:
        self.fmt, self.msgs = fmt, msgs
        self._handles: dict[str, Any] = {}
        if fmt == "ros1":
            from rosbags.rosbag1 import Writer as Writer1

            self.w1 = Writer1(path)
            if compression:
                self.w1.set_compression(Writer1.CompressionFormat[compression.upper()])
            self.w1.open()
        elif fmt.startswith("ros2"):
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Writer2
            from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

            plugin = StoragePlugin.MCAP if fmt == "ros2-mcap" else StoragePlugin.SQLITE3
            self.w2 = Writer2(path, version=9, storage_plugin=plugin)
            if compression:
                self.w2.set_compression(
                    CompressionMode.MESSAGE, CompressionFormat[compression.upper()]
                )
            self.w2.open()
        else:
            from mcap.writer import CompressionType
            from mcap.writer import Writer as McapWriter

            self._file = path.open("xb")
            ctype = CompressionType[(compression or "none").upper()]
            self.wm = McapWriter(self._file, compression=ctype)
            self.wm.start(
                profile="ros1" if fmt == "mcap-ros1" else "ros2", library="gemnav bagwrite"
            )

    def add(self, topic: str, msgtype: str) -> None:
        store = self.msgs.store
        if self.fmt == "ros1":
            self._handles[topic] = self.w1.add_connection(topic, msgtype, typestore=store)
        elif self.fmt.startswith("ros2"):
            self._handles[topic] = self.w2.add_connection(topic, msgtype, typestore=store)
        else:
            ros1 = self.fmt == "mcap-ros1"
            name = msgtype.replace("/msg/", "/") if ros1 else msgtype
            schema = self.wm.register_schema(
                name, "ros1msg" if ros1 else "ros2msg", self.msgs.msgdef(msgtype).encode()
            )
            self._handles[topic] = self.wm.register_channel(
                topic, "ros1" if ros1 else "cdr", schema
            )

    def write(self, topic: str, recv_ns: int, data: bytes) -> None:
        h = self._handles[topic]
        if self.fmt == "ros1":
            self.w1.write(h, recv_ns, data)
        elif self.fmt.startswith("ros2"):
            self.w2.write(h, recv_ns, data)
        else:
            self.wm.add_message(h, log_time=recv_ns, data=data, publish_time=recv_ns)

    def close(self) -> None:
        if self.fmt == "ros1":
            self.w1.close()
        elif self.fmt.startswith("ros2"):
            self.w2.close()
        else:
            self.wm.finish()
            self._file.close()


def _tagged(
    topic: str, samples: Iterable[PoseSample | ImageSample]
) -> Iterator[tuple[int, str, Any]]:
    for s in samples:
        yield s.recv_ns, topic, s


def write_recording(
    path: Path,
    fmt: Format,
    *,
    image_topic: str,
    pose_topic: str,
    poses: Iterable[PoseSample],
    images: Iterable[ImageSample],
    pose_type: PoseType = "odometry",
    raw_images: bool = False,
    frame_id: str = "odom",
    compression: str | None = None,
    extra_topics: dict[str, Iterable[PoseSample | ImageSample]] | None = None,
) -> Path:
    """Write one recording; returns the path written (a file, or a folder for ROS2 bags).

    ``poses`` and ``images`` must each be in receive-time order; they are merged by
    ``recv_ns`` and streamed, so no more than one image is held at a time. ``extra_topics``
    maps further topics to samples: image samples become CompressedImage (bytes) or Image
    (arrays), pose samples ``pose_type`` messages; an empty iterable adds no topic.
    """
    path = Path(path)
    problems = []
    if fmt not in FORMATS:
        problems.append(f"format {fmt!r} unknown; choose one of {', '.join(FORMATS)}")
    if pose_type not in POSE_MSGTYPES:
        problems.append(
            f"pose_type {pose_type!r} unknown; choose one of {', '.join(POSE_MSGTYPES)}"
        )
    allowed = {"ros1": ("lz4", "bz2"), "mcap-ros1": ("zstd", "lz4"), "mcap-ros2": ("zstd", "lz4")}
    ok_comp = allowed.get(fmt, ("zstd",))
    if compression is not None and compression not in ok_comp:
        problems.append(f"compression {compression!r} not available for {fmt}; choose {ok_comp}")
    if path.exists():
        problems.append(f"{path} exists already; the writer never overwrites")
    if problems:
        raise GemNavDataError("write_recording: " + "; ".join(problems))

    msgs = _Messages(ros1=fmt in ("ros1", "mcap-ros1"))
    streams: list[Iterator[tuple[int, str, Any]]] = [
        _tagged(pose_topic, poses),
        _tagged(image_topic, images),
    ]
    topic_raw: dict[str, bool] = {image_topic: raw_images}
    extra_first: dict[str, PoseSample | ImageSample] = {}
    for topic, samples in (extra_topics or {}).items():
        it = iter(samples)
        first = next(it, None)
        if first is None:
            continue
        extra_first[topic] = first
        topic_raw[topic] = isinstance(first, ImageSample) and not isinstance(first.data, bytes)
        streams.append(_tagged(topic, itertools.chain([first], it)))

    sink = _Sink(path, fmt, msgs, compression)
    try:
        types: dict[str, str] = {
            pose_topic: POSE_MSGTYPES[pose_type],
            image_topic: RAW_IMAGE if raw_images else COMPRESSED_IMAGE,
        }
        for topic, first in extra_first.items():
            types[topic] = (
                POSE_MSGTYPES[pose_type]
                if isinstance(first, PoseSample)
                else RAW_IMAGE
                if topic_raw[topic]
                else COMPRESSED_IMAGE
            )
        for topic, msgtype in types.items():
            sink.add(topic, msgtype)
        for recv_ns, topic, s in heapq.merge(*streams, key=lambda r: r[0]):
            if isinstance(s, PoseSample):
                msg = msgs.pose(topic, s, pose_type, frame_id)
            else:
                msg = msgs.image(topic, s, topic_raw[topic])
            sink.write(topic, int(recv_ns), msgs.serialize(msg, types[topic]))
    finally:
        sink.close()
    return path


def write_image_folder(
    path: Path,
    samples: Iterable[FolderSample],
    *,
    table: Literal["csv", "parquet"] = "csv",
    orientation: Literal["quat", "rpy"] = "quat",
) -> Path:
    """Write an image folder (format in the module docstring); returns ``path``."""
    path = Path(path)
    if path.exists():
        raise GemNavDataError(f"{path} exists already; the writer never overwrites")
    if table not in ("csv", "parquet") or orientation not in ("quat", "rpy"):
        raise GemNavDataError(
            f"write_image_folder: table must be csv|parquet (got {table!r}), "
            f"orientation quat|rpy (got {orientation!r})"
        )
    (path / "images").mkdir(parents=True)
    rows: list[tuple[int, float, float, float, float, float, float, float, str]] = []
    for s in samples:
        name = ""
        if s.jpeg is not None:
            name = f"images/{len(rows):06d}.jpg"
            (path / name).write_bytes(s.jpeg)
        rows.append((int(s.stamp_ns), *map(float, s.xyz_m), *map(float, s.quat_xyzw), name))  # type: ignore[arg-type]
    df = pd.DataFrame(
        rows, columns=["stamp_ns", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw", "image"]
    )
    df["stamp_ns"] = df["stamp_ns"].astype(np.int64)
    if orientation == "rpy":
        roll, pitch, yaw = quat_to_rpy(df[["qx", "qy", "qz", "qw"]].to_numpy())
        df = df.drop(columns=["qx", "qy", "qz", "qw"])
        df.insert(4, "roll_rad", roll)
        df.insert(5, "pitch_rad", pitch)
        df.insert(6, "yaw_rad", yaw)
    if table == "csv":
        df.to_csv(path / "poses.csv", index=False)
    else:
        df.to_parquet(path / "poses.parquet", index=False)
    return path
