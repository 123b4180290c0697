"""``gemnav-data extract`` end to end on synthetic recordings of known motion."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from conftest import DATA, T0_NS, circle, line_with_stop, tiny_jpeg

from gemnav_data.cli import main
from gemnav_data.framestore import INDEX_COLUMNS, INDEX_FILE, POSES_FILE, REPORT_FILE, open_store
from gemnav_data.geometry import wrap_angle
from gemnav_data.synthetic.bagwrite import ImageSample


def extract(capsys, *argv: str | Path) -> tuple[int, str]:
    rc = main(["extract", *map(str, argv)])
    out = capsys.readouterr()
    return rc, out.out + out.err


def report(store: Path) -> dict[str, dict]:
    return {r["group"]: r for r in json.loads((store / REPORT_FILE).read_text())["bags"]}


def files_state(root: Path) -> dict[str, tuple[int, int]]:
    return {
        str(p.relative_to(root)): (p.stat().st_mtime_ns, p.stat().st_ino)
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != REPORT_FILE
    }


def test_circle_poses_match_the_analytic_pose_at_each_image_stamp(
    make_bag, tmp_path, capsys
) -> None:
    bag = make_bag("circle", duration_s=6.0, odom_hz=50, cam_hz=15, latency_ms=(10, 40))
    rc, _ = extract(
        capsys, bag, "--corpus", "scand", "--out", tmp_path / "frames", "--workers", "1"
    )
    assert rc == 0
    store = open_store(tmp_path / "frames" / "scand")
    (traj,) = store.index["traj_id"]
    poses = store.poses(traj)
    assert len(poses) > 80  # 15 Hz camera under a 20 Hz rate: every frame kept
    xyz, yaw = circle((poses["stamp_ns"].to_numpy() - T0_NS) / 1e9)
    err_m = np.linalg.norm(poses[["x_m", "y_m", "z_m"]].to_numpy() - xyz, axis=1)
    assert err_m.max() < 0.003
    assert np.abs(wrap_angle(poses["yaw_rad"].to_numpy() - yaw)).max() < 1e-3
    # syncing on receive time instead would be off by the 10-40 ms latency: 10-40 mm at 1 m/s
    row = store.index.iloc[0]
    assert row["stamp_source"] == "header" and row["robot"] == "spot"
    assert row["path_length_m"] == pytest.approx(row["duration_s"] * 1.0, rel=1e-3)
    for w, h, img in zip(poses["width"], poses["height"], poses["image"], strict=True):
        assert (w, h) == (32, 24)
        assert (store.root / traj / img).read_bytes() in {
            tiny_jpeg(k) for k in range(8)
        }  # byte for byte


def test_receive_time_fallback_is_reported(make_bag, tmp_path, capsys) -> None:
    bag = make_bag("nostamp", duration_s=2.0, zero_image_stamps=True)
    rc, out = extract(capsys, bag, "--corpus", "scand", "--out", tmp_path / "frames")
    assert rc == 0
    assert "receive time used" in out
    r = report(tmp_path / "frames" / "scand")["nostamp"]
    assert r["stamp_source"] == "receive" and r["stamp_fallback"]["images"] == r["images_read"]
    assert open_store(tmp_path / "frames" / "scand").index["stamp_source"].tolist() == ["receive"]


def _segments(store: Path) -> list[np.ndarray]:
    s = open_store(store)
    return [s.poses(t)["stamp_ns"].to_numpy() for t in s.index["traj_id"]]


def test_cut_at_a_time_gap_at_a_jump_and_not_at_a_stop(make_bag, tmp_path, capsys) -> None:
    def gap_and_jump(t_s, xyz, yaw):
        xyz[t_s >= 4.0, 1] += 3.0  # odometry jumps 3 m sideways at t = 4 s

    stop = make_bag("stop", motion=line_with_stop, duration_s=5.0)
    jump = make_bag("jump", motion=line_with_stop, duration_s=6.0, pose_edit=gap_and_jump)
    # a 1.5 s camera dropout (> max_time_gap_s = 1 s) from t = 1.0 s to 2.5 s
    from conftest import synth_samples

    poses, images = synth_samples(motion=line_with_stop, duration_s=4.0)
    images = [s for s in images if not T0_NS + 1.0e9 <= s.stamp_ns < T0_NS + 2.5e9]
    gap = make_bag("gap", poses=poses, images=images)
    rc, _ = extract(capsys, stop, jump, gap, "--corpus", "scand", "--out", tmp_path / "frames")
    assert rc == 0
    rep = report(tmp_path / "frames" / "scand")
    store = tmp_path / "frames" / "scand"
    segs = {
        g: [
            s
            for s, t in zip(_segments(store), open_store(store).index["source_group"], strict=True)
            if t == g
        ]
        for g in ("stop", "jump", "gap")
    }
    assert len(segs["stop"]) == 1 and rep["stop"]["segments"] == 1  # the 1.5 s stop does not cut
    assert rep["stop"]["frames_kept"] == rep["stop"]["images_read"]
    a, b = segs["gap"]
    assert a[-1] < T0_NS + 1.0e9 <= T0_NS + 2.5e9 <= b[0] and rep["gap"]["cuts"]["time_gap"] == 1
    a, b = segs["jump"]
    assert a[-1] < T0_NS + 4.0e9 < b[0] and rep["jump"]["cuts"]["pose_jump"] >= 1
    # only the one frame whose pose is interpolated across the jump is lost
    assert rep["jump"]["frames_kept"] >= rep["jump"]["images_read"] - 1
    assert b[0] - a[-1] < 2 * 1e9 / 15 + 1e7


def test_bad_frames_are_dropped_and_counted(make_bag, tmp_path, capsys) -> None:
    from conftest import synth_samples

    def nan_window(t_s, xyz, yaw):
        xyz[(t_s >= 1.5) & (t_s < 1.8)] = np.nan

    poses, images = synth_samples(duration_s=3.0, pose_edit=nan_window)
    bad = {3, 7, 20}
    images = [
        ImageSample(s.recv_ns, s.stamp_ns, s.data[: len(s.data) // 2] if k in bad else s.data)
        for k, s in enumerate(images)
    ]
    dup = images[10]
    images.insert(11, ImageSample(dup.recv_ns + 1, dup.stamp_ns, tiny_jpeg(5)))  # same header stamp
    images.append(
        ImageSample(images[-1].recv_ns + 1, images[-1].stamp_ns + 10_000_000_000, tiny_jpeg())
    )
    bag = make_bag("bad", poses=poses, images=images)
    rc, _ = extract(capsys, bag, "--corpus", "scand", "--out", tmp_path / "frames")
    assert rc == 0
    r = report(tmp_path / "frames" / "scand")["bad"]
    d = r["dropped"]
    assert d["corrupt_jpeg"] == 3 and d["duplicate_stamp"] == 1 and d["no_pose_within_bound"] == 1
    assert d["nonfinite_pose"] >= 4 and r["segments"] == 2 and r["cuts"]["nonfinite"] == 1
    assert r["frames_kept"] == r["images_read"] - sum(d.values())
    assert "no EOI" in r["first_corrupt"]
    # the duplicate keeps the first message received
    s = open_store(tmp_path / "frames" / "scand")
    first = s.poses(s.index["traj_id"][0])
    k = int(np.flatnonzero(first["stamp_ns"].to_numpy() == dup.stamp_ns)[0])
    assert (s.root / s.index["traj_id"][0] / first["image"][k]).read_bytes() == dup.data


def test_rerun_is_a_noop_and_overwrite_redoes(make_bag, tmp_path, capsys) -> None:
    bag = make_bag("b", duration_s=2.0)
    args = (bag, "--corpus", "scand", "--out", tmp_path / "frames")
    assert extract(capsys, *args)[0] == 0
    before = files_state(tmp_path / "frames" / "scand")
    assert any(k.endswith(INDEX_FILE) for k in before) and any(k.endswith(".jpg") for k in before)
    rc, out = extract(capsys, *args)
    assert rc == 0 and "up_to_date" in out
    assert files_state(tmp_path / "frames" / "scand") == before  # nothing rewritten
    assert extract(capsys, *args, "--overwrite")[0] == 0
    after = files_state(tmp_path / "frames" / "scand")
    assert after.keys() == before.keys()
    traj = [k for k in before if k.endswith(POSES_FILE)]
    assert all(after[k] != before[k] for k in traj)  # redone
    # a changed profile setting is refused without --overwrite
    prof = tmp_path / "p.toml"
    prof.write_text(
        Path("recipes/corpora/scand.toml").read_text().replace("rate_hz = 20.0", "rate_hz = 5.0")
    )
    rc, out = extract(capsys, *args, "--profile", prof)
    assert rc == 1 and "with other settings" in out and "--overwrite" in out


def test_same_input_gives_the_same_frame_store(make_bag, tmp_path, capsys) -> None:
    bags = [
        make_bag("a", duration_s=2.0, seed=1),
        make_bag("b", "mcap-ros2", duration_s=2.0, seed=2),
    ]
    for out, workers in (("one", "1"), ("two", "2")):
        assert (
            extract(
                capsys, *bags, "--corpus", "scand", "--out", tmp_path / out, "--workers", workers
            )[0]
            == 0
        )
    one, two = tmp_path / "one" / "scand", tmp_path / "two" / "scand"
    files = sorted(str(p.relative_to(one)) for p in one.rglob("*") if p.is_file())
    assert files == sorted(str(p.relative_to(two)) for p in two.rglob("*") if p.is_file())
    assert len([f for f in files if f.endswith(POSES_FILE)]) == 2
    for f in files:
        assert (one / f).read_bytes() == (two / f).read_bytes(), f


@pytest.mark.parametrize(
    "fmt",
    [
        "ros1",
        "ros1-lz4",
        "ros2-sqlite3",
        "ros2-mcap",
        "mcap-ros1",
        "mcap-ros2",
        "folder-csv",
        "folder-parquet",
    ],
)
def test_every_format_extracts(make_bag, tmp_path, capsys, fmt: str) -> None:
    base = fmt.removesuffix("-lz4")
    bag = make_bag("rec", base, compression="lz4" if fmt == "ros1-lz4" else None, duration_s=2.0)
    profile = "tokenwalker" if fmt.startswith("folder") else "scand"
    rc, out = extract(capsys, bag, "--corpus", profile, "--out", tmp_path / "frames")
    assert rc == 0, out
    s = open_store(tmp_path / "frames" / profile)
    poses = s.poses(s.index["traj_id"][0])
    assert len(poses) >= (4 if profile == "tokenwalker" else 25)
    xyz, _ = circle((poses["stamp_ns"].to_numpy() - T0_NS) / 1e9)
    assert np.abs(poses[["x_m", "y_m", "z_m"]].to_numpy() - xyz).max() < 0.003


def test_raw_images_are_encoded_once(make_bag, tmp_path, capsys) -> None:
    bag = make_bag("raw", "ros2-sqlite3", raw=True, duration_s=1.0)
    assert extract(capsys, bag, "--corpus", "scand", "--out", tmp_path / "frames")[0] == 0
    s = open_store(tmp_path / "frames" / "scand")
    assert (
        bool(s.index["raw_encoded"].iloc[0])
        and s.index["image_msgtype"].iloc[0] == "sensor_msgs/msg/Image"
    )
    r = report(tmp_path / "frames" / "scand")["raw"]
    assert r["raw_encoded"] == r["images_read"]
    img = cv2.imread(str(s.image_path(s.index["traj_id"][0], 0)))
    assert img.shape == (24, 32, 3)


def test_topic_overrides_and_scand_robot_choice(make_bag, tmp_path, capsys) -> None:
    custom = make_bag(
        "custom",
        image_topic="/cam/compressed",
        pose_topic="/pose",
        pose_type="pose_stamped",
        duration_s=1.0,
    )
    jackal = make_bag(
        "jackal",
        image_topic="/camera/rgb/image_raw/compressed",
        pose_topic="/jackal_velocity_controller/odom",
        duration_s=1.0,
    )
    rc, out = extract(capsys, custom, jackal, "--corpus", "scand", "--out", tmp_path / "a")
    assert rc == 1 and "custom.bag: no image topic" in out
    idx = open_store(tmp_path / "a" / "scand").index
    assert idx[["robot", "image_topic", "pose_topic"]].values.tolist() == [
        ["jackal", "/camera/rgb/image_raw/compressed", "/jackal_velocity_controller/odom"]
    ]
    rc, _ = extract(
        capsys,
        custom,
        "--corpus",
        "scand",
        "--out",
        tmp_path / "b",
        "--image-topic",
        "/cam/compressed",
        "--pose-topic",
        "/pose",
    )
    assert rc == 0
    idx = open_store(tmp_path / "b" / "scand").index
    assert idx[["image_topic", "pose_topic", "pose_msgtype"]].values.tolist() == [
        ["/cam/compressed", "/pose", "geometry_msgs/msg/PoseStamped"]
    ]


def test_bad_recordings_are_skipped_with_a_reason_and_the_rest_extracted(
    make_bag, tmp_path, capsys
) -> None:
    from test_bags import _unindexed

    good = make_bag("good", duration_s=1.0)
    src = tmp_path / "in"
    src.mkdir()
    (src / "cut.bag").write_bytes(good.read_bytes()[:3000])
    _unindexed(good, src / "live.bag.active")
    shutil.copy(DATA / "rosbagjs" / "no-messages.bag", src)
    shutil.copy(DATA / "rosbagjs" / "example.bag", src)
    shutil.copy(good, src / "good.bag")
    nopose = make_bag("nopose", pose_topic="/other", duration_s=0.5)
    rc, _ = extract(
        capsys, src, nopose, "--corpus", "scand", "--out", tmp_path / "f", "--workers", "2"
    )
    assert rc == 1
    r = report(tmp_path / "f" / "scand")
    assert r["good"]["status"] == "extracted"
    reasons = {g: r[g]["reason"] for g in r if g != "good"}
    assert "cut.bag: cannot open the ROS1 bag" in reasons["cut"]
    assert "live.bag.active: ROS1 bag is not indexed" in reasons["live"]
    assert "no-messages.bag: the recording holds no messages" in reasons["no-messages"]
    assert "example.bag: no image topic" in reasons["example"]
    assert "nopose.bag: no pose topic" in reasons["nopose"] and "/other" in reasons["nopose"]
    assert all(r[g]["status"] == "skipped" for g in reasons)
    assert open_store(tmp_path / "f" / "scand").index["source_group"].tolist() == ["good"]
    assert not [p for p in (tmp_path / "f" / "scand").iterdir() if p.name.startswith(".tmp-")]


def test_ros2_fixture_with_only_a_corrupt_image_is_skipped(tmp_path, capsys) -> None:
    rc, _ = extract(
        capsys,
        DATA / "rosbags-rs" / "test_bag_sqlite3",
        "--corpus",
        "scand",
        "--out",
        tmp_path,
        "--image-topic",
        "/test/sensor_msgs/compressed_image",
        "--pose-topic",
        "/test/nav_msgs/odometry",
    )
    assert rc == 1
    r = report(tmp_path / "scand")["test_bag_sqlite3"]
    assert (
        r["status"] == "skipped"
        and "no frames kept" in r["reason"]
        and "corrupt_jpeg 2" in r["reason"]
    )
    assert not (tmp_path / "scand" / INDEX_FILE).exists()  # nothing that looks like success


def test_output_folder_with_other_data_is_refused(make_bag, tmp_path, capsys) -> None:
    bag = make_bag("b", duration_s=0.5)
    (tmp_path / "out" / "scand").mkdir(parents=True)
    (tmp_path / "out" / "scand" / "thesis.tex").write_text("mine")
    rc, out = extract(capsys, bag, "--corpus", "scand", "--out", tmp_path / "out")
    assert rc == 2 and "holds other data" in out and "thesis.tex" in out


def test_unwritable_output_path_is_a_clear_error(make_bag, tmp_path, capsys) -> None:
    bag = make_bag("b", duration_s=0.5)
    (tmp_path / "file").write_text("x")
    rc, out = extract(capsys, bag, "--corpus", "scand", "--out", tmp_path / "file" / "frames")
    assert rc == 2 and "cannot write the frame store here" in out and "--out" in out


def test_usage_errors(tmp_path, capsys) -> None:
    rc, out = extract(
        capsys, tmp_path / "nope.bag", "--corpus", "bad name", "--out", tmp_path, "--workers", "0"
    )
    assert rc == 2
    assert "--corpus 'bad name'" in out and "--workers" in out and "nope.bag" in out


def test_index_columns(make_bag, tmp_path, capsys) -> None:
    bag = make_bag("b", duration_s=1.0)
    assert extract(capsys, bag, "--corpus", "scand", "--out", tmp_path / "frames")[0] == 0
    idx = pd.read_parquet(tmp_path / "frames" / "scand" / INDEX_FILE)
    for col in (
        *INDEX_COLUMNS,
        "image_topic",
        "pose_topic",
        "stamp_source",
        "sync_max_gap_s",
        "settings_hash",
    ):
        assert col in idx.columns
    assert idx["traj_id"].tolist() == ["b_000"] and idx["source_group"].tolist() == ["b"]
    # 15 Hz camera under the 20 Hz rate: every frame is kept, the real rate is recorded
    assert idx["mean_rate_hz"].iloc[0] == pytest.approx(15.0, rel=0.01)
