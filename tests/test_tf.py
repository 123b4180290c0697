"""Poses from /tf: bags written with rosbags, poses recomputed here with 4x4 matrices.

The tree written: ``odom -> base_footprint`` (dynamic, 50 Hz, moving on a circle),
``base_footprint -> base_stabilized`` (dynamic, 20 Hz, small roll and pitch),
``base_stabilized -> base_link`` (/tf_static, lifted and pitched), ``base_link -> camera``
(/tf_static), and a separate tree ``map -> gps`` (dynamic) that connects to nothing.
The reference composes the links by hand (numpy matrices; scipy's Slerp for the rotations,
np.interp for the positions), sharing nothing with gemnav_data.tf or gemnav_data.sync.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from conftest import T0_NS, tiny_jpeg
from rosbags.typesys import get_types_from_msg
from scipy.spatial.transform import Rotation, Slerp

from gemnav_data.bags import open_recording
from gemnav_data.cli import main
from gemnav_data.errors import GemNavDataError
from gemnav_data.profiles import profile_from_dict
from gemnav_data.synthetic.bagwrite import ImageSample, _Messages, _Sink

TF = "tf2_msgs/msg/TFMessage"
IMG = "/image_raw/compressed"
SECONDS = 4.0


@functools.cache
def _links() -> dict[str, Any]:
    """Every link's samples: name -> (parent, child, stamps_ns or None, xyz (n,3), quat (n,4))."""
    t1 = np.arange(0, SECONDS, 0.02)
    yaw = 0.4 * t1
    p1 = np.stack([2.0 * np.cos(0.4 * t1), 2.0 * np.sin(0.4 * t1), 0 * t1], -1)
    q1 = Rotation.from_euler("z", (yaw + np.pi / 2)[:, None]).as_quat()
    t2 = np.arange(0, SECONDS, 0.05) + 0.007
    q2 = Rotation.from_euler("xy", np.stack([0.05 * np.sin(t2), 0.03 * np.cos(t2)], -1)).as_quat()
    p2 = np.stack([0.01 * t2, 0 * t2, 0.02 + 0 * t2], -1)
    t3 = np.arange(0, SECONDS, 0.1)
    q3 = Rotation.from_euler("z", 0.1 * t3[:, None]).as_quat()
    p3 = np.stack([10 + t3, 0 * t3, 0 * t3], -1)
    return {
        "odom_fp": ("odom", "base_footprint", (T0_NS + t1 * 1e9).astype(np.int64), p1, q1),
        "fp_stab": ("base_footprint", "base_stabilized", (T0_NS + t2 * 1e9).astype(np.int64),
                    p2, q2),
        "stab_link": ("base_stabilized", "base_link", None, np.array([[0.1, 0.0, 0.3]]),
                      Rotation.from_euler("y", 0.2).as_quat()[None]),
        "link_cam": ("base_link", "camera", None, np.array([[0.2, 0.05, 0.1]]),
                     Rotation.from_euler("zyx", [0.3, -0.1, 0.05]).as_quat()[None]),
        "map_gps": ("map", "gps", (T0_NS + t3 * 1e9).astype(np.int64), p3, q3),
    }


def _image_stamps() -> np.ndarray:
    return (T0_NS + (0.113 + np.arange(0, SECONDS - 0.3, 0.1)) * 1e9).astype(np.int64)


def _write_tf_bag(path: Path, fmt: str, zero_stamps: bool = False, slash: bool = False) -> Path:
    """A recording with images and the tree above on /tf and /tf_static, in receive order."""
    msgs = _Messages(ros1=fmt in ("ros1", "mcap-ros1"))
    if TF not in msgs.store.types:  # Noetic's store has no tf2_msgs: its one-line definition
        msgs.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
    t = msgs.t
    sink = _Sink(path, fmt, msgs, None)
    events: list[tuple[int, str, Any]] = []

    def stamped(parent: str, child: str, stamp: int, p: np.ndarray, q: np.ndarray) -> Any:
        name = (lambda f: "/" + f) if slash else (lambda f: f)
        return t["geometry_msgs/msg/TransformStamped"](
            header=msgs.header("/tf", 0 if zero_stamps else int(stamp), name(parent)),
            child_frame_id=name(child),
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](*map(float, p)),
                rotation=t["geometry_msgs/msg/Quaternion"](*map(float, q)),
            ),
        )

    statics = []
    for parent, child, stamps, p, q in _links().values():
        if stamps is None:
            statics.append(stamped(parent, child, T0_NS, p[0], q[0]))
            continue
        for i, s in enumerate(stamps.tolist()):
            msg = t[TF](transforms=[stamped(parent, child, s, p[i], q[i])])
            events.append((s + 3_000_000, "/tf", msg))
    events.append((T0_NS - 1, "/tf_static", t[TF](transforms=statics)))
    for k, s in enumerate(_image_stamps().tolist()):
        img = ImageSample(s + 9_000_000, 0 if zero_stamps else s, tiny_jpeg(k))
        events.append((img.recv_ns, IMG, msgs.image(IMG, img, raw=False)))
    events.sort(key=lambda e: e[0])
    try:
        for topic, msgtype in (("/tf", TF), ("/tf_static", TF),
                               (IMG, "sensor_msgs/msg/CompressedImage")):
            sink.add(topic, msgtype)
        for recv, topic, msg in events:
            msgtype = TF if topic.startswith("/tf") else "sensor_msgs/msg/CompressedImage"
            sink.write(topic, recv, msgs.serialize(msg, msgtype))
    finally:
        sink.close()
    return path


def _matrix(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(q).as_matrix()
    m[:3, 3] = p
    return m


def _link_at(name: str, t_ns: int) -> np.ndarray | None:
    """The 4x4 transform of one link at t (None when not bracketed within 0.25 s)."""
    _parent, _child, stamps, p, q = _links()[name]
    if stamps is None:
        return _matrix(p[0], q[0])
    if not stamps[0] <= t_ns <= stamps[-1]:
        return None
    j = int(np.searchsorted(stamps, t_ns))
    if stamps[j] - t_ns > 250_000_000 or t_ns - stamps[max(j - 1, 0)] > 250_000_000:
        return None
    ts = (stamps - T0_NS) / 1e9
    x = (t_ns - T0_NS) / 1e9
    pos = np.array([np.interp(x, ts, p[:, k]) for k in range(3)])
    rot = Slerp(ts, Rotation.from_quat(q))([x])[0]
    return _matrix(pos, rot.as_quat())


def _expected(chain: list[tuple[str, bool]], t_ns: np.ndarray) -> list[np.ndarray | None]:
    out: list[np.ndarray | None] = []
    for t in t_ns.tolist():
        m = np.eye(4)
        for name, forward in chain:
            link = _link_at(name, t)
            if link is None:
                m = None
                break
            m = m @ (link if forward else np.linalg.inv(link))
        out.append(m)
    return out


def _profile_toml(tmp_path: Path, **tf: str) -> Path:
    keys = "".join(f'{k} = "{v}"\n' for k, v in tf.items())
    p = tmp_path / "tfbot.toml"
    p.write_text(
        f'name = "tfbot"\n{keys}rate_hz = 20.0\n'
        f'[[robots]]\nname = "tfbot"\nimage_topics = ["{IMG}"]\npose_topics = ["/tf"]\n'
    )
    return p


def _extract(tmp_path: Path, bag: Path, *flags: str) -> tuple[int, Path]:
    out = tmp_path / "frames"
    rc = main(["extract", str(bag), "--corpus", "tfbot", "--out", str(out),
               "--profile", str(_profile_toml(tmp_path)), *flags])
    return rc, out / "tfbot"


def _check_store(corpus: Path, chain: list[tuple[str, bool]], stamps_from: str = "header") -> int:
    index = pd.read_parquet(corpus / "index.parquet")
    assert (index["pose_topic"] == "/tf").all() and (index["stamp_source"] == stamps_from).all()
    n = 0
    for traj in index["traj_id"]:
        poses = pd.read_parquet(corpus / traj / "poses.parquet")
        if stamps_from == "header":
            want = _expected(chain, poses["stamp_ns"].to_numpy())
        else:  # receive time of the images; the reference uses the tf receive times (+3 ms)
            want = _expected(chain, poses["stamp_ns"].to_numpy() - 3_000_000)
        for row, m in zip(poses.itertuples(), want, strict=True):
            assert m is not None
            got = _matrix(np.array([row.x_m, row.y_m, row.z_m]),
                          np.array([row.qx, row.qy, row.qz, row.qw]))
            np.testing.assert_allclose(got, m, atol=1e-6)
        n += len(poses)
    return n


FORWARD = [("odom_fp", True), ("fp_stab", True), ("stab_link", True)]


@pytest.mark.parametrize("fmt", ["ros1", "ros2-sqlite3", "ros2-mcap", "mcap-ros2"])
def test_tf_chain_poses_match_hand_composition(tmp_path: Path, fmt: str) -> None:
    bag = _write_tf_bag(tmp_path / "tfbag", fmt)
    rc, corpus = _extract(tmp_path, bag, "--tf-parent", "odom", "--tf-child", "base_link")
    assert rc == 0
    # every image bracketed by both dynamic links is kept (the first lies before fp_stab's first)
    want = [m is not None for m in _expected(FORWARD, _image_stamps())]
    assert _check_store(corpus, FORWARD) == sum(want) > 30
    report = json.loads((corpus / "extract_report.json").read_text())["bags"][0]
    assert report["tf_chain"] == "odom -> base_footprint -> base_stabilized -> base_link"


def test_tf_chain_walks_links_backwards_and_profile_keys(tmp_path: Path) -> None:
    """camera -> odom: every link inverted; frames from the profile, leading '/' ignored."""
    bag = _write_tf_bag(tmp_path / "tfbag.bag", "ros1", slash=True)
    out = tmp_path / "frames"
    prof = _profile_toml(tmp_path, tf_parent="/camera", tf_child="odom")
    rc = main(["extract", str(bag), "--corpus", "tfbot", "--out", str(out), "--profile", str(prof)])
    assert rc == 0
    back = [("link_cam", False), ("stab_link", False), ("fp_stab", False), ("odom_fp", False)]
    assert _check_store(out / "tfbot", back) > 30


def test_tf_zero_stamps_use_receive_time(tmp_path: Path) -> None:
    bag = _write_tf_bag(tmp_path / "tfbag.bag", "ros1", zero_stamps=True)
    rc, corpus = _extract(tmp_path, bag, "--tf-parent", "odom", "--tf-child", "base_link")
    assert rc == 0
    assert _check_store(corpus, FORWARD, stamps_from="receive") > 30


def test_tf_chain_that_does_not_connect_lists_the_frames(tmp_path: Path, capsys) -> None:
    bag = _write_tf_bag(tmp_path / "tfbag.bag", "ros1")
    rc, corpus = _extract(tmp_path, bag, "--tf-parent", "odom", "--tf-child", "gps")
    assert rc == 1
    reason = json.loads((corpus / "extract_report.json").read_text())["bags"][0]["reason"]
    assert "no tf chain from 'odom' to 'gps'" in reason
    assert "['map', 'gps']" not in reason and "'gps', 'map'" in reason  # the other tree, listed
    assert "base_link" in reason
    rc, corpus = _extract(tmp_path, bag, "--tf-parent", "odom", "--tf-child", "base_lnk",
                          "--overwrite")
    reason = json.loads((corpus / "extract_report.json").read_text())["bags"][0]["reason"]
    assert rc == 1 and "['base_lnk'] not in /tf or /tf_static" in reason
    assert "frames present: ['base_footprint', 'base_link', 'base_stabilized', 'camera'" in reason


def test_tf_topic_needs_both_frames(tmp_path: Path, capsys) -> None:
    bag = _write_tf_bag(tmp_path / "tfbag.bag", "ros1")
    with pytest.raises(GemNavDataError, match="--tf-parent and --tf-child"):
        open_recording(bag, profile_from_dict(
            {"name": "x", "robots": [{"image_topics": [IMG], "pose_topics": ["/tf"]}]}))
    rc = main(["extract", str(bag), "--corpus", "tfbot", "--out", str(tmp_path / "f"),
               "--profile", str(_profile_toml(tmp_path)), "--tf-parent", "odom"])
    assert rc == 2 and "given together" in capsys.readouterr().err
    with pytest.raises(GemNavDataError, match="tf_parent and tf_child"):
        profile_from_dict({"name": "x", "tf_parent": "odom",
                           "robots": [{"image_topics": [IMG], "pose_topics": ["/tf"]}]})
