"""``gemnav-data synth``: recordings that real readers open, with the real topics and clocks."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from gemnav_data import cli
from gemnav_data.errors import GemNavDataError
from gemnav_data.synthetic.synth import PROFILES, plan_bag, synth_corpus
from gemnav_data.synthetic.world import World, WorldConfig

W, H = 48, 27
DURATION_S = 12.0


@dataclass
class TopicLog:
    """One topic as read back: its type, receive times, header stamps and first message."""

    msgtype: str
    first: Any
    recv: list[int] = field(default_factory=list)
    stamp: list[int] = field(default_factory=list)


def _read(path: Path) -> dict[str, TopicLog]:
    out: dict[str, TopicLog] = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for conn, recv, raw in reader.messages():
            msg: Any = reader.deserialize(raw, conn.msgtype)
            log = out.setdefault(conn.topic, TopicLog(conn.msgtype, msg))
            log.recv.append(recv)
            log.stamp.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
    return out


def _decode(data: Any) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(bytes(data), np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    return np.asarray(img)


@pytest.mark.parametrize(
    ("profile", "suffix"), [("scand-spot", ".bag"), ("scand-jackal", ".bag"), ("tokenwalker", "")]
)
def test_profiles_write_readable_recordings(tmp_path: Path, profile: str, suffix: str) -> None:
    prof = PROFILES[profile]
    paths = synth_corpus(
        tmp_path, profile, n_bags=2, duration_s=DURATION_S, width=W, height=H, seed=1
    )
    assert [p.name for p in paths] == [f"synth_{prof.robot}_{i:03d}{suffix}" for i in range(2)]
    topics = _read(paths[0])
    expected = {
        prof.image_topic: "sensor_msgs/msg/CompressedImage",
        prof.pose_topic: "nav_msgs/msg/Odometry",
    }
    if prof.distractor_topic:
        expected[prof.distractor_topic] = "sensor_msgs/msg/CompressedImage"
    assert {t: r.msgtype for t, r in topics.items()} == expected
    img, pose = topics[prof.image_topic], topics[prof.pose_topic]
    n_img, n_pose = len(img.recv), len(pose.recv)
    gaps = plan_bag(prof, 1, 0, DURATION_S).motion.gaps_s()
    recorded_s = DURATION_S - sum(g1 - g0 for g0, g1 in gaps)
    assert abs(n_img - recorded_s * prof.camera_hz) <= 2
    assert abs(n_pose - recorded_s * prof.pose_hz) <= 2
    assert n_pose > n_img
    for rec, (lo, hi) in ((img, prof.image_latency_s), (pose, prof.pose_latency_s)):
        lat_s = (np.array(rec.recv) - np.array(rec.stamp)) / 1e9
        assert lat_s.min() >= lo - 1e-6 and lat_s.max() <= hi + 1e-6 and np.ptp(lat_s) > 0
        assert np.all(np.diff(np.array(rec.stamp)) > 0)
    assert _decode(img.first.data).shape == (H, W, 3)
    assert img.first.format == "jpeg"
    # Every recording has its own motion.
    other = _read(paths[1])[prof.pose_topic].first
    assert other.pose.pose.position.x != pose.first.pose.pose.position.x


def test_gap_and_images_match_the_plan(tmp_path: Path) -> None:
    prof = PROFILES["scand-spot"]
    (path,) = synth_corpus(
        tmp_path, "scand-spot", n_bags=1, duration_s=40.0, width=W, height=H, seed=2
    )
    plan = plan_bag(prof, 2, 0, 40.0)
    ((g0, g1),) = plan.motion.gaps_s()
    topics = _read(path)
    for topic in (prof.image_topic, prof.pose_topic):
        t_s = (np.array(topics[topic].stamp) - plan.start_ns) / 1e9
        assert not np.any((t_s >= g0) & (t_s < g1))
        assert np.diff(t_s).max() >= 0.9 * (g1 - g0)
    # The odometry is the planned motion at the header stamp (not the receive time).
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic == prof.pose_topic]
        conn, _, raw = next(reader.messages(connections=conns))
        msg: Any = reader.deserialize(raw, conn.msgtype)
    t = (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec - plan.start_ns) / 1e9
    st = plan.motion.state(np.array([t]))
    assert msg.pose.pose.position.x == pytest.approx(st.x_m[0], abs=1e-9)
    # The index rebuilds the world; its render at the planned pose is the stored frame.
    index = json.loads((tmp_path / "synth_spot.json").read_text())
    entry = index["recordings"][0]
    assert entry["file"] == path.name and entry["gaps_s"] == [[g0, g1]]
    world = World(entry["world"]["seed"], WorldConfig(**entry["world"]["config"]))
    stamp0 = topics[prof.image_topic].stamp[0]
    st = plan.motion.state(np.array([(stamp0 - plan.start_ns) / 1e9]))
    want = world.render(st.x_m[0], st.y_m[0], st.yaw_rad[0], W, H, prof.hfov_deg)
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic == prof.image_topic]
        conn, _, raw = next(reader.messages(connections=conns))
        image: Any = reader.deserialize(raw, conn.msgtype)
    data = image.data
    ok, jpeg = cv2.imencode(".jpg", want, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok and bytes(data) == jpeg.tobytes()


def test_plain_mcap_and_pose_stamped(tmp_path: Path) -> None:
    (path,) = synth_corpus(
        tmp_path,
        "tokenwalker",
        n_bags=1,
        duration_s=DURATION_S,
        width=W,
        height=H,
        fmt="mcap-ros2",
        pose_type="pose_stamped",
    )
    assert path.name == "synth_tokenwalker_000.mcap"
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        chans = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        counts = summary.statistics.channel_message_counts  # type: ignore[union-attr]
        by_topic = {c.topic: counts[i] for i, c in summary.channels.items()}
    assert chans == {
        "/camera/color/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
        "/pose": "geometry_msgs/msg/PoseStamped",
    }
    assert by_topic["/pose"] == pytest.approx(
        10 * by_topic["/camera/color/image_raw/compressed"], abs=10
    )


def test_same_arguments_same_bytes(tmp_path: Path) -> None:
    a = synth_corpus(tmp_path / "a", "scand-jackal", 1, 6.0, W, H, seed=5)[0]
    b = synth_corpus(tmp_path / "b", "scand-jackal", 1, 6.0, W, H, seed=5)[0]
    c = synth_corpus(tmp_path / "c", "scand-jackal", 1, 6.0, W, H, seed=6)[0]
    assert a.read_bytes() == b.read_bytes() != c.read_bytes()


def test_refuses_to_overwrite(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = [
        "synth",
        "--out",
        str(tmp_path),
        "--profile",
        "scand-spot",
        "--bags",
        "1",
        "--duration-s",
        "5",
        "--width",
        "16",
        "--height",
        "9",
    ]
    assert cli.main(args) == 0
    bag = tmp_path / "synth_spot_000.bag"
    before = bag.read_bytes()
    assert cli.main(args) == 2
    assert "synth_spot_000.bag" in capsys.readouterr().err
    assert cli.main([*args, "--seed", "3", "--overwrite"]) == 0
    assert bag.read_bytes() != before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["synth_spot.json", "synth_spot_000.bag"]


def test_bad_settings_are_reported_together(tmp_path: Path) -> None:
    with pytest.raises(GemNavDataError, match=r"--bags.*--duration-s.*--width"):
        synth_corpus(tmp_path, "scand-spot", n_bags=0, duration_s=1.0, width=4, height=4)
    with pytest.raises(GemNavDataError, match="profile 'nope' unknown"):
        synth_corpus(tmp_path, "nope")
    assert not any(tmp_path.iterdir())


def test_end_to_end_extract_cuts_at_the_gap(tmp_path: Path) -> None:
    from gemnav_data.framestore import open_store
    from gemnav_data.geometry import wrap_angle

    prof = PROFILES["scand-spot"]
    synth_corpus(tmp_path / "bags", "scand-spot", 1, 40.0, W, H, seed=4)
    frames = tmp_path / "frames"
    rc = cli.main(
        [
            "extract",
            str(tmp_path / "bags"),
            "--corpus",
            "scand",
            "--out",
            str(frames),
            "--workers",
            "1",
        ]
    )
    assert rc == 0
    store = open_store(frames / "scand")
    plan = plan_bag(prof, 4, 0, 40.0)
    ((g0, g1),) = plan.motion.gaps_s()
    index = store.index.sort_values("traj_id")
    assert len(index) == 2 and set(index["robot"]) == {"spot"}
    spans = []
    for traj_id in index["traj_id"]:
        poses = store.poses(traj_id)
        t = (poses["stamp_ns"].to_numpy() - plan.start_ns) / 1e9
        spans.append((t[0], t[-1]))
        st = plan.motion.state(t)
        # Poses interpolated at the header stamps: the planned motion, to within odometry
        # interpolation error (50 Hz samples of a smooth path).
        assert np.abs(poses["x_m"].to_numpy() - st.x_m).max() < 5e-3
        assert np.abs(wrap_angle(poses["yaw_rad"].to_numpy() - st.yaw_rad)).max() < 5e-3
        # No faster than the profile's 20 Hz within the extractor's 25% decimation tolerance.
        assert np.diff(t).min() >= 0.75 / 20.0 - 1e-3
        assert _decode(store.image_path(traj_id, 0).read_bytes()).shape == (H, W, 3)
    spans.sort()
    assert spans[0][1] < g0 and spans[1][0] >= g1
    assert spans[1][0] - spans[0][1] < (g1 - g0) + 0.2
    recorded_s = 40.0 - (g1 - g0)
    n_frames = int(index["n_frames"].sum())
    assert recorded_s * 20.0 - 6 <= n_frames <= recorded_s * prof.camera_hz + 1
