"""Readers: every container round-trips, real fixture bags read, bad input gets a clear message."""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import DATA, T0_NS, tiny_jpeg

from gemnav_data.bags import ImageMsg, PoseMsg, detect_container, open_recording
from gemnav_data.errors import GemNavDataError
from gemnav_data.profiles import load_profile
from gemnav_data.synthetic.bagwrite import ImageSample, PoseSample

SCAND = load_profile("scand")
TURTLES = ["example.bag", "example-lz4.bag", "example-bz2.bag"]
BAG_FORMATS = [
    ("ros1", None),
    ("ros1", "lz4"),
    ("ros1", "bz2"),
    ("ros2-sqlite3", None),
    ("ros2-sqlite3", "zstd"),
    ("ros2-mcap", None),
    ("mcap-ros1", None),
    ("mcap-ros2", None),
    ("mcap-ros2", "zstd"),
]


def _samples(n: int = 6) -> tuple[list[PoseSample], list[ImageSample]]:
    poses = [
        PoseSample(
            T0_NS + i * 20_000_000 + 7,
            T0_NS + i * 20_000_000,
            (0.1 * i, -0.2 * i, 0.01),
            (0.0, 0.0, np.sin(0.05 * i), np.cos(0.05 * i)),
        )
        for i in range(3 * n)
    ]
    images = [
        ImageSample(T0_NS + i * 60_000_000 + 11, T0_NS + i * 60_000_000 + 3, tiny_jpeg(i))
        for i in range(n)
    ]
    return poses, images


def _read(rec: object) -> tuple[list[PoseMsg], list[ImageMsg]]:
    msgs = list(rec.iter_messages())  # type: ignore[attr-defined]
    return [m for m in msgs if isinstance(m, PoseMsg)], [m for m in msgs if isinstance(m, ImageMsg)]


# every container with Odometry, and the other two pose types on a ROS1 and a CDR container
CASES = [(f, c, "odometry") for f, c in BAG_FORMATS] + [
    (f, None, t)
    for f in ("ros1", "mcap-ros2", "ros2-sqlite3")
    for t in ("pose_stamped", "pose_cov")
]


@pytest.mark.parametrize(("fmt", "compression", "pose_type"), CASES)
def test_bag_formats_round_trip(
    make_bag, fmt: str, compression: str | None, pose_type: str
) -> None:
    poses, images = _samples()
    path = make_bag(
        "b", fmt, poses=poses, images=images, compression=compression, pose_type=pose_type
    )
    with open_recording(path, SCAND) as rec:
        assert (
            rec.selection.robot == "spot" and rec.selection.image_topic == "/image_raw/compressed"
        )
        assert rec.n_selected() == len(poses) + len(images)
        got_p, got_i = _read(rec)
    assert [(m.recv_ns, m.stamp_ns) for m in got_i] == [(s.recv_ns, s.stamp_ns) for s in images]
    assert [bytes(m.jpeg) for m in got_i] == [s.data for s in images]
    assert [(m.recv_ns, m.stamp_ns, m[2:]) for m in got_p] == [
        (s.recv_ns, s.stamp_ns, (*s.xyz_m, *s.quat_xyzw)) for s in poses
    ]


@pytest.mark.parametrize("fmt", ["ros1", "ros2-sqlite3", "mcap-ros1", "mcap-ros2"])
@pytest.mark.parametrize("pose_type", ["odometry", "pose_stamped", "pose_cov"])
@pytest.mark.parametrize("frame_id", ["odom", "a_much_longer_frame"])
def test_fast_paths_match_the_generic_decoder(
    make_bag, fmt: str, pose_type: str, frame_id: str
) -> None:
    poses, images = _samples()
    path = make_bag("b", fmt, poses=poses, images=images, pose_type=pose_type, frame_id=frame_id)

    def read(rec: object) -> tuple[list[PoseMsg], list[tuple[int, int, bytes]]]:
        p, i = _read(rec)
        return p, [(m.recv_ns, m.stamp_ns, bytes(m.jpeg)) for m in i]

    with open_recording(path, SCAND) as rec:
        assert rec._fast is not None and rec._fast_pose is not None  # type: ignore[attr-defined]
        fast = read(rec)
        rec._fast = rec._fast_pose = None  # type: ignore[attr-defined]
        slow = read(rec)
    assert fast == slow and len(fast[1]) == len(images) and len(fast[0]) == len(poses)


def test_standard_hashes_match_rosbags_stores() -> None:
    from rosbags.typesys import Stores, get_typestore

    from gemnav_data.bags import STANDARD_HASHES

    ros1, ros2 = get_typestore(Stores.ROS1_NOETIC), get_typestore(Stores.ROS2_HUMBLE)
    for msgtype, (md5, rihs) in STANDARD_HASHES.items():
        assert ros1.generate_msgdef(msgtype)[1] == md5
        assert ros2.hash_rihs01(msgtype) == rihs


@pytest.mark.parametrize("fmt", ["ros1", "mcap-ros2"])
def test_raw_images_are_read_as_raw(make_bag, fmt: str) -> None:
    img = np.arange(24 * 32 * 3, dtype=np.uint8).reshape(24, 32, 3)
    poses, _ = _samples()
    path = make_bag(
        "b", fmt, poses=poses, images=[ImageSample(T0_NS + 5, T0_NS + 1, img)], raw=True
    )
    with open_recording(path, SCAND) as rec:
        (m,) = _read(rec)[1]
    assert m.jpeg is None and m.raw is not None
    assert (m.raw.width, m.raw.height, m.raw.encoding, m.raw.step) == (32, 24, "bgr8", 96)
    assert np.array_equal(np.asarray(m.raw.data).reshape(24, 32, 3), img)


@pytest.mark.parametrize("table", ["csv", "parquet"])
def test_image_folder_round_trip(make_bag, table: str) -> None:
    path = make_bag("f", f"folder-{table}", duration_s=1.0)
    assert detect_container(path) == "folder"
    with open_recording(path, load_profile("tokenwalker")) as rec:
        poses, images = _read(rec)
    assert len(poses) == 50 and len(images) == 17
    assert all(m.stamp_ns == m.recv_ns for m in images)
    assert bytes(images[1].jpeg) == tiny_jpeg(3)  # row 3 holds the second image
    p3 = next(p for p in poses if p.stamp_ns == images[1].stamp_ns)
    assert np.isfinite(p3[2:]).all()


def test_image_folder_with_rpy_columns(tmp_path: Path) -> None:
    from gemnav_data.synthetic.bagwrite import FolderSample, write_image_folder

    q = (0.0, 0.0, np.sin(0.3), np.cos(0.3))
    path = write_image_folder(
        tmp_path / "f", [FolderSample(5, (1.0, 2.0, 3.0), q, tiny_jpeg())], orientation="rpy"
    )
    with open_recording(path, SCAND) as rec:
        (p,), (i,) = _read(rec)
    np.testing.assert_allclose(p[2:], [1, 2, 3, *q], atol=1e-12)
    assert bytes(i.jpeg) == tiny_jpeg() and i.stamp_ns == 5


def test_image_folder_with_a_bad_table_lists_every_problem(tmp_path: Path) -> None:
    (tmp_path / "f").mkdir()
    (tmp_path / "f" / "poses.csv").write_text("stamp_ns,x_m\n1,2\n")
    with pytest.raises(GemNavDataError, match=r"poses.csv.*'y_m'.*'image'.*orientation"):
        open_recording(tmp_path / "f", SCAND)


@pytest.mark.parametrize("name", [*TURTLES, "example-unsorted-chunks.bag"])
def test_turtlesim_fixtures_read_with_their_own_custom_types(name: str) -> None:
    path = DATA / "rosbagjs" / name
    with open_recording(path, None) as rec:
        if name == "example-unsorted-chunks.bag":
            msgs = list(rec.read_topic("foo"))
            assert len(msgs) == 3 and all(isinstance(m.data, str) for _, m in msgs)  # type: ignore[attr-defined]
            from rosbags.rosbag1 import Reader

            with Reader(path) as r:  # file order here, rosbags' time order there: same set
                ref = [(t, bytes(raw)) for _, t, raw in r.messages()]
            got = [(t, bytes(raw)) for _, t, raw in rec._raw(["foo"])]  # type: ignore[attr-defined]
            assert sorted(got) == ref
            return
        assert rec.topics["/turtle1/pose"].msgtype == "turtlesim/msg/Pose"
        msgs = list(rec.read_topic("/turtle1/pose"))
    assert len(msgs) == 1344
    _, first = msgs[0]
    assert {"x", "y", "theta"} <= set(vars(first)) and 0 < first.x < 12  # type: ignore[attr-defined]
    assert [t for t, _ in msgs] == sorted(t for t, _ in msgs)  # recorded in order
    # the chunk walk yields exactly what rosbags' own reader does
    from rosbags.rosbag1 import Reader

    with Reader(path) as r:
        ref = [t for c, t, _ in r.messages() if c.topic == "/turtle1/pose"]
    assert [t for t, _ in msgs] == ref


@pytest.mark.parametrize("name", TURTLES)
def test_turtlesim_fixtures_have_no_image_topic(name: str) -> None:
    with pytest.raises(
        GemNavDataError, match=rf"{name}: no image topic.*image topics in this recording: none"
    ):
        open_recording(DATA / "rosbagjs" / name, SCAND)


def test_empty_bag() -> None:
    with pytest.raises(GemNavDataError, match=r"no-messages\.bag: the recording holds no messages"):
        open_recording(DATA / "rosbagjs" / "no-messages.bag", SCAND)


@pytest.mark.parametrize("name", ["test_bag_mcap", "test_bag_sqlite3"])
def test_ros2_fixtures(name: str) -> None:
    path = DATA / "rosbags-rs" / name
    with pytest.raises(
        GemNavDataError, match=r"image topics in this recording: /test/sensor_msgs/compressed_image"
    ):
        open_recording(path, SCAND)
    prof = SCAND.with_topics("/test/sensor_msgs/compressed_image", "/test/nav_msgs/odometry")
    with open_recording(path, prof) as rec:
        poses, images = _read(rec)
    assert len(poses) == 2 and len(images) == 2
    assert all(len(bytes(m.jpeg)) == 10 for m in images)  # the corrupt stub the extractor must drop
    assert poses[0][2:5] == (1.0, 2.0, 0.0)


def test_missing_pose_topic_lists_pose_topics(make_bag) -> None:
    path = make_bag("b", pose_topic="/vio/odom")
    with pytest.raises(
        GemNavDataError, match=r"b.bag: no pose topic.*pose topics in this recording: /vio/odom"
    ):
        open_recording(path, SCAND)


def test_wrong_type_on_a_candidate_topic_is_named(make_bag) -> None:
    path = make_bag("b", pose_topic="/pose", image_topic="/odom", duration_s=0.5)
    with pytest.raises(
        GemNavDataError,
        match=r"no image topic.*/odom is sensor_msgs/msg/CompressedImage, "
        r"not one of nav_msgs/msg/Odometry",
    ):
        open_recording(path, SCAND)


@pytest.mark.parametrize(
    ("robot", "image", "pose"),
    [
        ("spot", "/image_raw/compressed", "/odom"),
        ("jackal", "/camera/rgb/image_raw/compressed", "/jackal_velocity_controller/odom"),
    ],
)
def test_scand_profile_picks_the_robot_whose_topics_are_present(
    make_bag, robot: str, image: str, pose: str
) -> None:
    # a Jackal bag also carries a stereo camera; a Spot bag carries grey body cameras
    extra = {"/left/image_color/compressed": [ImageSample(T0_NS + 1, T0_NS + 1, tiny_jpeg())]}
    path = make_bag("b", image_topic=image, pose_topic=pose, extra_topics=extra, duration_s=0.5)
    with open_recording(path, SCAND) as rec:
        assert (rec.selection.robot, rec.selection.image_topic, rec.selection.pose_topic) == (
            robot,
            image,
            pose,
        )


def test_truncated_bag(make_bag, tmp_path: Path) -> None:
    path = make_bag("b")
    cut = tmp_path / "cut.bag"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(
        GemNavDataError, match=r"cut.bag: cannot open the ROS1 bag.*truncated or damaged"
    ):
        open_recording(cut, SCAND)


def test_unindexed_active_bag(make_bag, tmp_path: Path) -> None:
    active = _unindexed(make_bag("b"), tmp_path / "rec.bag.active")
    assert detect_container(active) == "ros1"
    with pytest.raises(
        GemNavDataError, match=r"rec.bag.active: ROS1 bag is not indexed.*rosbag reindex"
    ):
        open_recording(active, SCAND)


def _unindexed(bag: Path, out: Path) -> Path:
    """What a recorder leaves before it closes a bag: chunks, index_pos 0, no index records."""
    data = bytearray(bag.read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    (index_pos,) = struct.unpack_from("<Q", data, at)
    struct.pack_into("<Q", data, at, 0)
    out.write_bytes(bytes(data[:index_pos]))
    return out


def test_truncated_mcap(make_bag, tmp_path: Path) -> None:
    path = make_bag("m", "mcap-ros2")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size - 200])
    with pytest.raises(GemNavDataError, match=r"cut.mcap: .*(summary|truncated)"):
        open_recording(cut, SCAND)


def test_not_a_recording(tmp_path: Path) -> None:
    (tmp_path / "notes.bag").write_text("hello")
    with pytest.raises(GemNavDataError, match=r"notes\.bag: not a recording"):
        open_recording(tmp_path / "notes.bag", SCAND)
    shutil.copytree(DATA / "rosbags-rs" / "test_bag_mcap", tmp_path / "r2")
    assert detect_container(tmp_path / "r2") == "ros2"
