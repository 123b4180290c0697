"""Read recordings: one streaming pass yielding image and pose records.

Containers (``detect_container``):

- ``ros1``: a ROS1 bag file (recognised by its ``#ROSBAG V2.0`` magic, whatever the suffix),
  read with ``rosbags.rosbag1.Reader``.
- ``ros2``: a ROS2 bag folder (``metadata.yaml`` + sqlite3 or MCAP storage), ``rosbags.rosbag2``.
- ``mcap``: a plain ``.mcap`` file, ``ros1`` or ``ros2`` profile, read with the ``mcap`` library
  (rosbags' AnyReader refuses some plain MCAP profiles) and decoded with rosbags' serde from
  the schema text stored in the file.
- ``folder``: a folder of JPEG images plus ``poses.csv`` / ``poses.parquet`` (format in
  :mod:`gemnav_data.synthetic.bagwrite`).

Message types are registered from the recording's own definitions (custom types included),
lazily, for the topics actually decoded; a definition-less ROS2 connection falls back to the
ROS2 Humble types. Nothing holds more than one message (plus the library's current chunk).

Records yielded by ``Recording.iter_messages()``, in file order (not sorted: the caller sorts):

- ``ImageMsg(recv_ns, stamp_ns, jpeg, raw)``: ``jpeg`` the CompressedImage payload (a
  memoryview, not copied) or ``raw`` a ``RawImage`` for sensor_msgs/Image; ``stamp_ns`` the
  header stamp (0 when the recorder left it unset), ``recv_ns`` the bag's receive time.
- ``PoseMsg(recv_ns, stamp_ns, x_m, y_m, z_m, qx, qy, qz, qw)`` from nav_msgs/Odometry
  (pose.pose), geometry_msgs/PoseStamped (pose) or PoseWithCovarianceStamped (pose.pose).
- ``TfMsg(recv_ns, static, transforms)`` when the pose topic is a tf2_msgs/TFMessage topic
  (``/tf``; ``/tf_static`` is read with it): see :mod:`gemnav_data.tf`.
- ``BadMsg(recv_ns, is_image, problem)`` for a message whose bytes do not decode (0 bytes,
  garbage): one bad message costs that message, not the recording.

Topics are chosen by the corpus profile (``select_topics``): robots in order, and within a
robot the first candidate present with messages; which robot and topics won is ``selection``.
"""

from __future__ import annotations

import contextlib
import os
import stat
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from gemnav_data.errors import GemNavDataError
from gemnav_data.geometry import rpy_to_quat
from gemnav_data.jpeg import MAX_IMAGE_BYTES
from gemnav_data.paths import file_inside
from gemnav_data.profiles import CorpusProfile
from gemnav_data.tf import TF_STATIC_TOPIC, TF_TYPES, TfMsg, transforms_of

COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
RAW_IMAGE = "sensor_msgs/msg/Image"
IMAGE_TYPES = (COMPRESSED_IMAGE, RAW_IMAGE)
# pose message type -> attribute path from the message to its geometry_msgs/Pose
POSE_TYPES: dict[str, tuple[str, ...]] = {
    "nav_msgs/msg/Odometry": ("pose", "pose"),
    "geometry_msgs/msg/PoseStamped": ("pose",),
    "geometry_msgs/msg/PoseWithCovarianceStamped": ("pose", "pose"),
}
FOLDER_TABLES = ("poses.parquet", "poses.csv")
ROS1_MAGIC = b"#ROSBAG V2.0"
MCAP_MAGIC = b"\x89MCAP0\r\n"


class TopicInfo(NamedTuple):
    topic: str
    msgtype: str
    n_messages: int  # -1 when the container does not say


class RawImage(NamedTuple):
    width: int
    height: int
    encoding: str
    step: int
    data: np.ndarray | memoryview


class ImageMsg(NamedTuple):
    recv_ns: int
    stamp_ns: int
    jpeg: memoryview | bytes | None
    raw: RawImage | None


class PoseMsg(NamedTuple):
    recv_ns: int
    stamp_ns: int
    x_m: float
    y_m: float
    z_m: float
    qx: float
    qy: float
    qz: float
    qw: float


class BadMsg(NamedTuple):
    """A message on a selected topic whose bytes do not decode; counted and dropped."""

    recv_ns: int
    is_image: bool
    problem: str


@dataclass(frozen=True)
class Selection:
    """Which robot of the profile and which topics a recording is read with."""

    robot: str
    image_topic: str
    image_msgtype: str
    pose_topic: str
    pose_msgtype: str


def detect_container(path: Path) -> str | None:
    """``ros1`` | ``ros2`` | ``mcap`` | ``folder`` for a recording, None for anything else."""
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "ros2"
        if any((path / t).is_file() for t in FOLDER_TABLES):
            return "folder"
        return None
    if not path.is_file():
        return None
    with path.open("rb") as f:
        magic = f.read(12)
    if magic.startswith(ROS1_MAGIC):
        return "ros1"
    if magic.startswith(MCAP_MAGIC):
        return "mcap"
    return None


def select_topics(path: Path, topics: dict[str, TopicInfo], profile: CorpusProfile) -> Selection:
    """Apply the profile's candidates; a GemNavDataError lists what the recording does have."""
    present = {t: i for t, i in topics.items() if i.n_messages != 0}
    if not present:
        raise GemNavDataError(
            f"{path}: the recording holds no messages ({len(topics)} empty topics)"
        )
    wrong: list[str] = []
    found_image = False
    for robot in profile.robots:
        image = _first(robot.image_topics, present, IMAGE_TYPES, wrong)
        pose = _first(robot.pose_topics, present, (*POSE_TYPES, *TF_TYPES), wrong)
        found_image = found_image or image is not None
        if image and pose:
            return Selection(robot.name, image.topic, image.msgtype, pose.topic, pose.msgtype)

    def listing(types: tuple[str, ...]) -> str:
        have = [
            f"{i.topic} ({i.msgtype.replace('/msg/', '/')}, {i.n_messages} msgs)"
            for i in present.values()
            if i.msgtype in types
        ]
        return ", ".join(have) if have else "none"

    cands = "; ".join(
        f"{r.name}: images {list(r.image_topics)}, poses {list(r.pose_topics)}"
        for r in profile.robots
    )
    note = f" ({'; '.join(wrong)})" if wrong else ""
    what, kinds, flag = (
        ("pose", (*POSE_TYPES, *TF_TYPES), "--pose-topic")
        if found_image
        else ("image", IMAGE_TYPES, "--image-topic")
    )
    raise GemNavDataError(
        f"{path}: no {what} topic of profile {profile.name!r} ({cands}){note}; "
        f"{what} topics in this recording: {listing(kinds)}. "
        f"Pass {flag} or add the topic to the profile"
    )


def _first(
    cands: tuple[str, ...], present: dict[str, TopicInfo], types: tuple[str, ...], wrong: list[str]
) -> TopicInfo | None:
    for topic in cands:
        info = present.get(topic)
        if info is None:
            continue
        if info.msgtype in types:
            return info
        wrong.append(f"{topic} is {info.msgtype}, not one of {', '.join(types)}")
    return None


class Recording:
    """An open recording: ``topics``, the profile's ``selection``, and one streaming pass."""

    path: Path
    container: str
    topics: dict[str, TopicInfo]
    selection: Selection

    def iter_messages(self) -> Iterator[ImageMsg | PoseMsg | TfMsg | BadMsg]:
        raise NotImplementedError

    def pose_topics(self) -> list[str]:
        """The topics poses are read from: the pose topic, and /tf_static with a tf topic."""
        sel = self.selection
        static = self.topics.get(TF_STATIC_TOPIC)
        if (
            sel.pose_msgtype in TF_TYPES
            and static is not None
            and static.msgtype in TF_TYPES
            and sel.pose_topic != TF_STATIC_TOPIC
        ):
            return [sel.pose_topic, TF_STATIC_TOPIC]
        return [sel.pose_topic]

    def n_selected(self) -> int:
        """Messages on the selected topics (for a progress bar; -1 if unknown)."""
        sel = self.selection
        counts = [self.topics[t].n_messages for t in (sel.image_topic, *self.pose_topics())]
        return -1 if min(counts) < 0 else sum(counts)

    def close(self) -> None:
        pass

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_recording(path: str | Path, profile: CorpusProfile | None) -> Recording:
    """Open a recording of any container and select its topics; GemNavDataError if unusable.

    With ``profile`` None no topics are selected: only ``topics`` and ``read_topic`` are usable
    (inspection of any recording, custom types included).
    """
    path = Path(path)
    if not path.exists():
        raise GemNavDataError(f"{path}: no such file or folder")
    kind = detect_container(path)
    if kind is None:
        raise GemNavDataError(
            f"{path}: not a recording (expected a ROS1 .bag, a ROS2 bag folder with metadata.yaml, "
            f"a .mcap file, or a folder with {' or '.join(FOLDER_TABLES)})"
        )
    if kind == "folder":
        if profile is None:
            raise GemNavDataError(f"{path}: an image folder is opened with a corpus profile")
        return _FolderRecording(path, profile)
    bag = _BagRecording(path, kind)
    if profile is None:
        return bag
    try:
        bag.selection = select_topics(path, bag.topics, profile)
        if bag.selection.pose_msgtype in TF_TYPES and not (profile.tf_parent and profile.tf_child):
            raise GemNavDataError(
                f"{path}: pose topic {bag.selection.pose_topic} is a tf topic; say which "
                "transform is the pose with --tf-parent and --tf-child (e.g. odom, base_link) "
                "or the profile keys tf_parent and tf_child"
            )
        bag.prepare()
    except BaseException:
        bag.close()
        raise
    return bag


class _Types:
    """Deserialisers built from the recording's own message definitions."""

    def __init__(self, path: Path, ros1: bool) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.path, self.ros1 = path, ros1
        self.store = get_typestore(Stores.EMPTY)
        self._default_store = Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE

    def register(self, msgtype: str, fmt: str, text: str) -> None:
        """Register ``msgtype`` from its definition text (fmt ``msg`` | ``idl`` | ``none``)."""
        from rosbags.typesys import (
            TypesysError,
            get_types_from_idl,
            get_types_from_msg,
            get_typestore,
        )

        if msgtype in self.store.types:
            return
        try:
            if fmt == "msg":
                typs = get_types_from_msg(text, msgtype)
            elif fmt == "idl":
                sep = "=" * 80 + "\n"
                typs = {}
                parts = text.split(sep)[1:] if text.startswith(sep + "IDL: ") else ["\n" + text]
                for part in parts:
                    typs.update(get_types_from_idl(part.split("\n", 1)[1]))
            else:
                default = get_typestore(self._default_store)
                if msgtype not in default.types:
                    raise GemNavDataError(
                        f"{self.path}: type {msgtype} has no definition in the recording and is "
                        "not a standard ROS type; re-record with definitions stored"
                    )
                typs = {k: v for k, v in default.fielddefs.items()}
            self.store.register(typs)
        except TypesysError as exc:
            raise GemNavDataError(
                f"{self.path}: the recording's definition of {msgtype} cannot be parsed ({exc})"
            ) from exc

    def decoder(self, msgtype: str) -> Callable[[bytes | memoryview], Any]:
        des = self.store.deserialize_ros1 if self.ros1 else self.store.deserialize_cdr
        return lambda raw: des(raw, msgtype)

    def is_standard(self, msgtype: str) -> bool:
        """Whether the recording's definition of msgtype is the standard one (fast paths).

        Compared by the structural hash of the registered definition (ROS1 md5, ROS2
        RIHS01), so a renamed field or a custom type of the same name disables the fast path.
        """
        want = STANDARD_HASHES.get(msgtype)
        if want is None or msgtype not in self.store.types:
            return False
        try:
            have = (
                self.store.generate_msgdef(msgtype)[1]
                if self.ros1
                else self.store.hash_rihs01(msgtype)
            )
        except Exception:  # any failure just disables the fast path
            return False
        return have == want[0 if self.ros1 else 1]


# (ROS1 md5, ROS2 RIHS01) of the standard definitions (Noetic, Humble) the fast parsers assume;
# tests/test_bags.py checks them against rosbags' stores.
STANDARD_HASHES = {
    "sensor_msgs/msg/CompressedImage": (
        "8f7a12909da2c9d3332d540a0977563f",
        "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a",
    ),
    "nav_msgs/msg/Odometry": (
        "cd5e73d190d741a2f92e81eda573aca7",
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    ),
    "geometry_msgs/msg/PoseStamped": (
        "d3812c3cbc69362b77dc0b19b345f8f5",
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    ),
    "geometry_msgs/msg/PoseWithCovarianceStamped": (
        "953b798c0f514ff060a53a3498ce6246",
        "RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e",
    ),
}


def _compressed_ros1(raw: memoryview) -> tuple[int, memoryview]:
    """(stamp_ns, payload) of a standard ROS1 CompressedImage without a copy."""
    sec, nsec, flen = struct.unpack_from("<III", raw, 4)
    p = 16 + flen
    (fmtlen,) = struct.unpack_from("<I", raw, p)
    p += 4 + fmtlen
    (dlen,) = struct.unpack_from("<I", raw, p)
    p += 4
    if p + dlen != len(raw):
        raise ValueError("length mismatch")
    return sec * 1_000_000_000 + nsec, raw[p : p + dlen]


def _compressed_cdr(raw: memoryview) -> tuple[int, memoryview]:
    """(stamp_ns, payload) of a standard little-endian CDR CompressedImage without a copy."""
    if raw[0] != 0 or raw[1] != 1:  # only plain CDR_LE has this fixed layout
        raise ValueError("not CDR little-endian")
    sec, nsec, flen = struct.unpack_from("<iII", raw, 4)
    p = 16 + flen
    p = 4 + ((p - 4 + 3) & ~3)
    (fmtlen,) = struct.unpack_from("<I", raw, p)
    p += 4 + fmtlen
    p = 4 + ((p - 4 + 3) & ~3)
    (dlen,) = struct.unpack_from("<I", raw, p)
    p += 4
    if p + dlen > len(raw) or len(raw) - (p + dlen) > 3:
        raise ValueError("length mismatch")
    return sec * 1_000_000_000 + nsec, raw[p : p + dlen]


# Bytes after geometry_msgs/Pose in each pose type (covariance, twist): a length check.
_POSE_TAIL = {
    "nav_msgs/msg/Odometry": 36 * 8 + 6 * 8 + 36 * 8,
    "geometry_msgs/msg/PoseStamped": 0,
    "geometry_msgs/msg/PoseWithCovarianceStamped": 36 * 8,
}
_SEVEN_DOUBLES = struct.Struct("<7d")


def _pose_fast(msgtype: str, ros1: bool) -> Callable[[memoryview], tuple[int, tuple[float, ...]]]:
    """(stamp_ns, (x, y, z, qx, qy, qz, qw)) of a standard pose message without deserialising.

    Odometry at 50-100 Hz is most of a bag's messages; the generic deserialiser builds ~10
    objects per message, this reads 7 doubles at a computed offset.
    """
    odom = msgtype == "nav_msgs/msg/Odometry"
    tail = _POSE_TAIL[msgtype]

    def parse(raw: memoryview) -> tuple[int, tuple[float, ...]]:
        if ros1:
            sec, nsec, flen = struct.unpack_from("<III", raw, 4)
            p = 16 + flen
            if odom:
                p += 4 + struct.unpack_from("<I", raw, p)[0]
            if p + 56 + tail != len(raw):
                raise ValueError("length mismatch")
        else:
            if raw[0] != 0 or raw[1] != 1:
                raise ValueError("not CDR little-endian")
            sec, nsec, flen = struct.unpack_from("<iII", raw, 4)
            p = 16 + flen
            if odom:
                p = 4 + ((p - 4 + 3) & ~3)
                p += 4 + struct.unpack_from("<I", raw, p)[0]
            p = 4 + ((p - 4 + 7) & ~7)
            if not 0 <= len(raw) - (p + 56 + tail) <= 7:
                raise ValueError("length mismatch")
        return sec * 1_000_000_000 + nsec, _SEVEN_DOUBLES.unpack_from(raw, p)

    return parse


def _stamp_ns(msg: Any) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


class _BagRecording(Recording):
    """ROS1 bags, ROS2 bag folders and plain MCAP files: raw bytes in, records out."""

    def __init__(self, path: Path, kind: str) -> None:
        self.path, self.container = path, kind
        self._reader: Any = None
        self._file: Any = None
        self._conns: dict[str, list[Any]] = {}  # topic -> connections (ros1/ros2)
        self._defs: dict[str, tuple[str, str, str]] = {}  # topic -> (msgtype, fmt, text)
        try:
            if kind == "mcap":
                self._open_mcap()
            else:
                self._open_rosbags(kind)
        except GemNavDataError:
            self.close()
            raise
        except Exception as exc:  # rosbags/mcap raise several unrelated types for bad files
            self.close()
            raise GemNavDataError(_open_problem(path, kind, exc)) from exc

    def _open_rosbags(self, kind: str) -> None:
        from rosbags.interfaces import MessageDefinitionFormat as Mdf

        if kind == "ros1":
            from rosbags.rosbag1 import Reader as Reader1

            self._reader = Reader1(self.path)
        else:
            from rosbags.rosbag2 import Reader as Reader2

            self._reader = Reader2(self.path)
        self._reader.open()
        counts: dict[str, int] = {}
        for c in self._reader.connections:
            self._conns.setdefault(c.topic, []).append(c)
            counts[c.topic] = counts.get(c.topic, 0) + int(c.msgcount)
            fmt = {Mdf.MSG: "msg", Mdf.IDL: "idl"}.get(c.msgdef.format, "none")
            self._defs.setdefault(c.topic, (c.msgtype, fmt, c.msgdef.data))
        self.topics = {t: TopicInfo(t, self._defs[t][0], counts[t]) for t in sorted(self._conns)}
        self._types = _Types(self.path, ros1=kind == "ros1")

    def _open_mcap(self) -> None:
        from mcap.reader import make_reader
        from rosbags.typesys.msg import normalize_msgtype

        self._file = self.path.open("rb")
        self._reader = make_reader(self._file)
        summary = self._reader.get_summary()
        if summary is None:
            raise GemNavDataError(
                f"{self.path}: MCAP file has no summary section (the recorder did not close it); "
                "repair it with `mcap recover` and retry"
            )
        counts = summary.statistics.channel_message_counts if summary.statistics else None
        ros1 = None
        self.topics = {}
        for cid, ch in sorted(summary.channels.items()):
            schema = summary.schemas.get(ch.schema_id)
            enc = schema.encoding if schema else ""
            if ch.message_encoding not in ("ros1", "cdr") or enc not in (
                "ros1msg",
                "ros2msg",
                "ros2idl",
            ):
                msgtype = f"unsupported:{ch.message_encoding}/{enc or 'no schema'}"
            else:
                msgtype = normalize_msgtype(schema.name) if schema else ""
                ros1 = ch.message_encoding == "ros1" if ros1 is None else ros1
                fmt = "idl" if enc == "ros2idl" else "msg"
                self._defs[ch.topic] = (msgtype, fmt, schema.data.decode() if schema else "")
            n = int(counts.get(cid, 0)) if counts is not None else -1
            old = self.topics.get(ch.topic)
            self.topics[ch.topic] = TopicInfo(ch.topic, msgtype, n + (old.n_messages if old else 0))
        profile = self._reader.get_header().profile
        self._types = _Types(self.path, ros1=bool(ros1) if ros1 is not None else profile == "ros1")

    def prepare(self) -> None:
        """Register the selected topics' types and choose the fast image path where it is safe."""
        sel = self.selection
        for topic in (sel.image_topic, *self.pose_topics()):
            self._types.register(*self._defs[topic])
        self._decode_image = self._types.decoder(sel.image_msgtype)
        self._decode_pose = self._types.decoder(sel.pose_msgtype)
        self._fast: Callable[[memoryview], tuple[int, memoryview]] | None = None
        if sel.image_msgtype == COMPRESSED_IMAGE and self._types.is_standard(COMPRESSED_IMAGE):
            self._fast = _compressed_ros1 if self._types.ros1 else _compressed_cdr
        self._tf = sel.pose_msgtype in TF_TYPES
        self._decode_tf = (
            {t: self._types.decoder(self._defs[t][0]) for t in self.pose_topics()}
            if self._tf
            else {}
        )
        self._pose_path = POSE_TYPES.get(sel.pose_msgtype, ())
        self._fast_pose: Callable[[memoryview], tuple[int, tuple[float, ...]]] | None = None
        if not self._tf and self._types.is_standard(sel.pose_msgtype):
            self._fast_pose = _pose_fast(sel.pose_msgtype, self._types.ros1)

    def _raw(self, topics: list[str]) -> Iterator[tuple[str, int, memoryview]]:
        try:
            if self.container == "mcap":
                for _schema, ch, m in self._reader.iter_messages(
                    topics=topics, log_time_order=False
                ):
                    yield ch.topic, int(m.log_time), memoryview(m.data)
            else:
                conns = [c for t in topics for c in self._conns.get(t, [])]
                walk = _ros1_chunks(self._reader, conns) if self.container == "ros1" else None
                if walk is None:
                    walk = (
                        (c, t_ns, memoryview(raw))
                        for c, t_ns, raw in self._reader.messages(connections=conns)
                    )
                for c, t_ns, raw in walk:
                    yield c.topic, int(t_ns), raw
        except GemNavDataError:
            raise
        except Exception as exc:
            raise GemNavDataError(
                f"{self.path}: reading failed part-way ({type(exc).__name__}: {exc}); "
                "the file is damaged or truncated"
            ) from exc

    def iter_messages(self) -> Iterator[ImageMsg | PoseMsg | TfMsg | BadMsg]:
        sel = self.selection
        img_topic = sel.image_topic
        for topic, recv_ns, raw in self._raw([sel.image_topic, *self.pose_topics()]):
            is_image = topic == img_topic
            rec: ImageMsg | PoseMsg | TfMsg | BadMsg
            try:
                if is_image:
                    rec = self._image(recv_ns, raw)
                elif self._tf:
                    msg = self._decode_tf[topic](raw)
                    rec = TfMsg(recv_ns, topic == TF_STATIC_TOPIC, transforms_of(msg))
                else:
                    rec = self._pose(recv_ns, raw)
            except Exception as exc:  # the serde raises many types for bad bytes
                # One message whose bytes do not decode (0 bytes, garbage) costs that message.
                rec = BadMsg(recv_ns, is_image, f"{type(exc).__name__}: {exc}"[:200])
            yield rec

    def _image(self, recv_ns: int, raw: memoryview) -> ImageMsg:
        if self._fast is not None:
            try:
                stamp, payload = self._fast(raw)
                return ImageMsg(recv_ns, stamp, payload, None)
            except (ValueError, struct.error):
                pass  # unusual padding or endianness: the generic decoder below knows
        m = self._decode_image(raw)
        if self.selection.image_msgtype == COMPRESSED_IMAGE:
            return ImageMsg(recv_ns, _stamp_ns(m), memoryview(m.data), None)
        return ImageMsg(
            recv_ns,
            _stamp_ns(m),
            None,
            RawImage(int(m.width), int(m.height), str(m.encoding), int(m.step), m.data),
        )

    def _pose(self, recv_ns: int, raw: memoryview) -> PoseMsg:
        if self._fast_pose is not None:
            try:
                stamp, v = self._fast_pose(raw)
                return PoseMsg(recv_ns, stamp, *v)
            except (ValueError, struct.error):
                pass  # unusual padding or endianness: the generic decoder below knows
        m = self._decode_pose(raw)
        pose = m
        for attr in self._pose_path:
            pose = getattr(pose, attr)
        p, q = pose.position, pose.orientation
        return PoseMsg(
            recv_ns,
            _stamp_ns(m),
            float(p.x),
            float(p.y),
            float(p.z),
            float(q.x),
            float(q.y),
            float(q.z),
            float(q.w),
        )

    def read_topic(self, topic: str) -> Iterator[tuple[int, Any]]:
        """Decode any topic with the recording's own definitions: (recv_ns, message)."""
        if topic not in self._defs:
            raise GemNavDataError(
                f"{self.path}: no decodable topic {topic!r}; topics: {sorted(self.topics)}"
            )
        msgtype = self._defs[topic][0]
        self._types.register(*self._defs[topic])
        decode = self._types.decoder(msgtype)
        for _topic, recv_ns, raw in self._raw([topic]):
            yield recv_ns, decode(raw)

    def close(self) -> None:
        if self._reader is not None and self.container != "mcap":
            # a reader that failed to open cannot be closed either
            with contextlib.suppress(Exception):
                self._reader.close()
        self._reader = None
        if self._file is not None:
            self._file.close()
            self._file = None


_U32 = struct.Struct("<I")
_TIME = struct.Struct("<II")


def _ros1_chunks(reader: Any, conns: list[Any]) -> Iterator[tuple[Any, int, memoryview]] | None:
    """Messages of ``conns`` in file order, walking each chunk's records once.

    rosbags' ``messages()`` yields in time order through a per-message index merge and header
    parse (~20 us a message); the caller sorts anyway, and odometry outnumbers images 3:1, so
    the records of each needed chunk are walked in sequence instead (~3 us a record). Chunks
    holding none of ``conns`` are not read. Uses the reader's parsed chunk table; None (use
    ``messages()``) if this rosbags version does not expose it.
    """
    infos, chunks, bio = (getattr(reader, a, None) for a in ("chunk_infos", "chunks", "bio"))
    if infos is None or chunks is None or bio is None:
        return None
    by_id = {c.id: c for c in conns}

    def walk() -> Iterator[tuple[Any, int, memoryview]]:
        for info in sorted(infos, key=lambda i: i.pos):
            if not by_id.keys() & info.connection_counts.keys():
                continue
            chunk = chunks[info.pos]
            bio.seek(chunk.datapos)
            packed = bio.read(chunk.datasize)
            if len(packed) != chunk.datasize:
                raise ValueError(f"chunk at byte {info.pos} is cut short")
            buf = memoryview(chunk.decompressor(packed))
            p, end = 0, len(buf)
            while p < end:
                (hlen,) = _U32.unpack_from(buf, p)
                header = bytes(buf[p + 4 : p + 4 + hlen])
                p += 4 + hlen
                (dlen,) = _U32.unpack_from(buf, p)
                p += 4 + dlen
                op, conn, t_ns = _record_header(header)
                if op == 2 and conn in by_id:  # MSGDATA of a wanted connection
                    yield by_id[conn], t_ns, buf[p - dlen : p]

    return walk()


def _record_header(h: bytes) -> tuple[int, int, int]:
    """(op, conn, time ns) from a ROS1 record header of ``len=name=value`` fields."""
    op = conn = t_ns = -1
    q, n = 0, len(h)
    while q < n:
        (flen,) = _U32.unpack_from(h, q)
        q += 4
        eq = h.index(b"=", q)
        name, v = h[q:eq], eq + 1
        if name == b"op":
            op = h[v]
        elif name == b"conn":
            (conn,) = _U32.unpack_from(h, v)
        elif name == b"time":
            sec, nsec = _TIME.unpack_from(h, v)
            t_ns = sec * 1_000_000_000 + nsec
        q += flen
    return op, conn, t_ns


def _open_problem(path: Path, kind: str, exc: Exception) -> str:
    text = f"{type(exc).__name__}: {exc}"
    if "not indexed" in str(exc):
        return (
            f"{path}: ROS1 bag is not indexed (an unfinished recording such as a .bag.active); "
            f"run `rosbag reindex {path.name}` and retry ({text})"
        )
    if kind == "ros1":
        return (
            f"{path}: cannot open the ROS1 bag ({text}); the file is truncated or damaged: "
            "if the recording was cut off, `rosbag reindex` may recover it"
        )
    if kind == "ros2":
        return (
            f"{path}: cannot open the ROS2 bag folder ({text}); "
            "check metadata.yaml and its storage files"
        )
    return (
        f"{path}: cannot open the MCAP file ({text}); "
        "it is truncated or damaged: try `mcap recover`"
    )


class _FolderRecording(Recording):
    """A folder of JPEG files plus a pose table; each row is a pose, rows with ``image`` images.

    The profile's topic candidates do not apply (there are no topics): the first robot of the
    profile is recorded, and the table and its ``image`` column stand in for the topics.
    """

    def __init__(self, path: Path, profile: CorpusProfile) -> None:
        import pandas as pd

        self.path, self.container = path, "folder"
        table = next(path / t for t in FOLDER_TABLES if (path / t).is_file())
        try:
            df = (
                pd.read_parquet(table)
                if table.suffix == ".parquet"
                else pd.read_csv(
                    table, dtype={"image": str}, keep_default_na=False, na_values={"": ""}
                )
            )
        except Exception as exc:  # pandas/pyarrow raise many types for a bad table
            raise GemNavDataError(f"{table}: cannot read the pose table ({exc})") from exc
        problems = []
        for col in ("stamp_ns", "x_m", "y_m", "image"):
            if col not in df.columns:
                problems.append(f"missing column {col!r}")
        if not {"qx", "qy", "qz", "qw"} <= set(df.columns) and "yaw_rad" not in df.columns:
            problems.append(
                "needs orientation columns qx, qy, qz, qw or roll_rad, pitch_rad, yaw_rad"
            )
        if "stamp_ns" in df.columns and not pd.api.types.is_integer_dtype(df["stamp_ns"]):
            problems.append(
                f"stamp_ns must be integer nanoseconds, got dtype {df['stamp_ns'].dtype}"
            )
        if problems:
            raise GemNavDataError(
                f"{table}: not a pose table ({'; '.join(problems)}); "
                f"columns found: {list(df.columns)}; see the image folder format in the README"
            )
        cols = {
            c: pd.to_numeric(df[c], errors="coerce").to_numpy(np.float64)
            for c in df.columns
            if c not in ("stamp_ns", "image")
        }
        self._stamp_ns = df["stamp_ns"].to_numpy(np.int64)
        zero = np.zeros(len(df))
        self._xyz = np.stack([cols["x_m"], cols["y_m"], cols.get("z_m", zero)], axis=-1)
        self._quat = quat_from_table(cols)
        names = [str(x) if isinstance(x, str) else "" for x in df["image"].tolist()]
        self._image = _image_files(path, table, names)
        n_img = sum(1 for x in self._image if x is not None)
        self.topics = {
            table.name: TopicInfo(table.name, "table/pose", len(df)),
            "image": TopicInfo("image", "table/jpeg", n_img),
        }
        if n_img == 0:
            raise GemNavDataError(f"{table}: no row names an image (column 'image' is empty)")
        self.selection = Selection(
            profile.robots[0].name, "image", "table/jpeg", table.name, "table/pose"
        )

    def iter_messages(self) -> Iterator[ImageMsg | PoseMsg]:
        for i, t in enumerate(self._stamp_ns.tolist()):
            x, y, z = self._xyz[i].tolist()
            qx, qy, qz, qw = self._quat[i].tolist()
            yield PoseMsg(t, t, x, y, z, qx, qy, qz, qw)
            image = self._image[i]
            if image is not None:
                yield ImageMsg(t, t, read_image_file(image), None)


def _image_files(root: Path, table: Path, names: list[str]) -> list[Path | None]:
    """Each row's image, resolved inside ``root``; a GemNavDataError names the first bad row.

    Refused before any work: a path that is absolute or resolves (symlinks included) outside
    the folder, and anything but a regular file (a FIFO would block, /dev/zero never ends, a
    folder is no image) or a file over ``MAX_IMAGE_BYTES``. A missing file is not refused:
    like any unreadable payload it is counted as a corrupt image.
    """
    out: list[Path | None] = []
    for i, name in enumerate(names):
        if not name:
            out.append(None)
            continue
        where = f"{table}: row {i} (image {name!r})"
        try:
            real = file_inside(root, name)
        except ValueError as exc:
            raise GemNavDataError(
                f"{where}: {exc}; image paths must be relative and stay inside {root}"
            ) from exc
        try:
            st = real.stat()
        except OSError:
            out.append(real)  # missing: read as b"" and counted corrupt
            continue
        if not stat.S_ISREG(st.st_mode):
            raise GemNavDataError(
                f"{where}: {real} is not a regular file ({_file_kind(st.st_mode)}); "
                "name a JPEG file in the image column"
            )
        if st.st_size > MAX_IMAGE_BYTES:
            raise GemNavDataError(
                f"{where}: {st.st_size} bytes, more than the {MAX_IMAGE_BYTES} a camera frame "
                "can plausibly be; name a JPEG file in the image column"
            )
        out.append(real)
    return out


def _file_kind(mode: int) -> str:
    kinds = ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
             (stat.S_ISBLK, "a block device"), (stat.S_ISDIR, "a folder"),
             (stat.S_ISSOCK, "a socket"))
    return next((name for test, name in kinds if test(mode)), "not a plain file")


def read_image_file(path: Path) -> bytes:
    """The bytes of a regular file of at most ``MAX_IMAGE_BYTES``; b"" for anything else.

    Opened without blocking and checked again after opening (the file may have been swapped
    since the table was checked), and never read past the bound.
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOFOLLOW", 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        return b""
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return b""
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(MAX_IMAGE_BYTES + 1)
    except OSError:
        return b""
    finally:
        os.close(fd)
    return data if len(data) <= MAX_IMAGE_BYTES else b""


def quat_from_table(cols: dict[str, np.ndarray]) -> np.ndarray:
    """(n, 4) xyzw quaternions from qx..qw columns, or roll/pitch/yaw (rad) columns."""
    if all(k in cols for k in ("qx", "qy", "qz", "qw")):
        return np.stack([cols[k] for k in ("qx", "qy", "qz", "qw")], axis=-1)
    zero = np.zeros_like(cols["yaw_rad"])
    return rpy_to_quat(cols.get("roll_rad", zero), cols.get("pitch_rad", zero), cols["yaw_rad"])
