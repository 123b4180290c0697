"""One bad message costs that message, not the bag; clock jumps; absurd profiles; lying JPEG
headers (issue 9). Bad bytes are written with rosbags' and mcap's own writers."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import T0_NS, synth_samples, tiny_jpeg

from gemnav_data.cli import main
from gemnav_data.framestore import REPORT_FILE, open_store
from gemnav_data.jpeg import JpegError, jpeg_info
from gemnav_data.synthetic.bagwrite import ImageSample, PoseSample

# edit(topic, k-th message on that topic, bytes) -> the bytes to write instead
Edit = Callable[[str, int, bytes], bytes]


def rewrite_ros1(src: Path, dst: Path, edit: Edit) -> Path:
    from rosbags.rosbag1 import Reader, Writer

    with Reader(src) as r, Writer(dst) as w:
        conns = {c.id: w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data,
                                        md5sum=c.digest) for c in r.connections}
        seen: dict[str, int] = {}
        for c, t_ns, raw in r.messages():
            k = seen[c.topic] = seen.get(c.topic, -1) + 1
            w.write(conns[c.id], t_ns, edit(c.topic, k, bytes(raw)))
    return dst


def rewrite_mcap(src: Path, dst: Path, edit: Edit) -> Path:
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with src.open("rb") as fin, dst.open("wb") as fout:
        reader = make_reader(fin)
        w = Writer(fout)
        w.start(profile=reader.get_header().profile, library="test")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        seen: dict[str, int] = {}
        for schema, ch, m in reader.iter_messages(log_time_order=False):
            if ch.id not in channels:
                assert schema is not None
                if schema.id not in schemas:
                    schemas[schema.id] = w.register_schema(schema.name, schema.encoding,
                                                           schema.data)
                channels[ch.id] = w.register_channel(ch.topic, ch.message_encoding,
                                                     schemas[schema.id])
            k = seen[ch.topic] = seen.get(ch.topic, -1) + 1
            w.add_message(channels[ch.id], log_time=m.log_time, publish_time=m.publish_time,
                          data=edit(ch.topic, k, bytes(m.data)))
        w.finish()
    return dst


def extract(capsys: pytest.CaptureFixture[str], out: Path, *argv: object) -> tuple[int, str]:
    rc = main(["extract", *map(str, argv), "--corpus", "scand", "--out", str(out),
               "--workers", "1"])
    text = capsys.readouterr()
    return rc, text.out + text.err


def report_row(out: Path) -> dict:
    return json.loads((out / "scand" / REPORT_FILE).read_text())["bags"][0]


GARBAGE = bytes(range(7, 250, 3))


@pytest.mark.parametrize("fmt", ["ros1", "mcap-ros2"])
@pytest.mark.parametrize("bad", [b"", GARBAGE], ids=["empty", "garbage"])
def test_a_bad_image_and_a_bad_pose_message_cost_only_themselves(
    make_bag, tmp_path: Path, capsys, fmt: str, bad: bytes
) -> None:
    good = make_bag("good", fmt, duration_s=3.0)
    edit: Edit = lambda topic, k, raw: bad if (topic, k) in {  # noqa: E731
        ("/image_raw/compressed", 5), ("/odom", 40)} else raw
    rewrite = rewrite_ros1 if fmt == "ros1" else rewrite_mcap
    bag = rewrite(good, tmp_path / f"bad{good.suffix}", edit)
    rc, text = extract(capsys, tmp_path / "ref", good)
    ref = report_row(tmp_path / "ref")
    rc, text = extract(capsys, tmp_path / "frames", bag)
    row = report_row(tmp_path / "frames")
    assert rc == 0 and row["status"] == "extracted", text
    assert row["dropped"]["bad_message"] == 1 and row["bad_pose_messages"] == 1
    assert row["images_read"] == ref["images_read"] - 1
    assert row["poses_read"] == ref["poses_read"] - 1
    assert ref["frames_kept"] - 1 <= row["frames_kept"] <= ref["frames_kept"]
    assert "undecodable messages dropped" in text and "Traceback" not in text
    header = text.splitlines()[0].split()
    line = next(ln for ln in text.splitlines() if ln.startswith("bad "))
    assert line.split()[header.index("badmsg")] == "2"


def test_a_clock_jump_is_cut_and_both_sides_kept(make_bag, tmp_path: Path, capsys) -> None:
    """A robot boots on a 1970 clock for 1.5 s, then NTP sets 2023: stamps jump by 53 years."""
    poses, images = synth_samples(duration_s=3.0)
    boot = T0_NS + 1_500_000_000
    shift = T0_NS - 5_000_000_000  # the first half is stamped 5 s after the epoch

    def back(s: PoseSample | ImageSample) -> PoseSample | ImageSample:
        if s.stamp_ns >= boot:
            return s
        return replace(s, recv_ns=s.recv_ns - shift, stamp_ns=s.stamp_ns - shift)

    bag = make_bag("jump", poses=[back(p) for p in poses], images=[back(i) for i in images])
    rc, text = extract(capsys, tmp_path / "frames", bag)
    row = report_row(tmp_path / "frames")
    assert rc == 0, text
    assert row["segments"] == 2 and row["cuts"]["time_gap"] == 1
    index = open_store(tmp_path / "frames" / "scand").index.sort_values("first_stamp_ns")
    assert index["first_stamp_ns"].iloc[0] < 10**11 < T0_NS <= index["first_stamp_ns"].iloc[1]
    assert (index["n_frames"] > 15).all()  # ~22 frames each side at 15 Hz


@pytest.mark.parametrize("setting", ["rate_hz = 1e9", "rate_hz = inf", "max_time_gap_s = inf",
                                     "rate_hz = nan", "min_frames = \"2\"", "val_only = \"no\""])
def test_absurd_profile_settings_are_a_named_error(make_bag, tmp_path: Path, capsys,
                                                  setting: str) -> None:
    bag = make_bag("b", duration_s=1.0)
    profile = tmp_path / "p.toml"
    key = setting.split(" ")[0]
    profile.write_text(f'name = "p"\n{setting}\n[[robots]]\nname = "spot"\n'
                       'image_topics = ["/image_raw/compressed"]\npose_topics = ["/odom"]\n')
    rc, text = extract(capsys, tmp_path / "frames", bag, "--profile", profile)
    assert rc == 2
    assert f"{profile}: invalid corpus profile" in text and f" {key} = " in text
    assert len(text.strip().splitlines()) == 1
    assert "Traceback" not in text and not (tmp_path / "frames").exists()


def lying_jpeg(width: int, height: int) -> bytes:
    """tiny_jpeg with its start-of-frame header edited to claim width x height."""
    data = bytearray(tiny_jpeg(1))
    sof = data.index(b"\xff\xc0")
    data[sof + 5:sof + 9] = bytes([height >> 8, height & 255, width >> 8, width & 255])
    return bytes(data)


def test_jpeg_headers_that_lie_are_rejected() -> None:
    data = lying_jpeg(60000, 60000)
    assert len(data) < 1000
    with pytest.raises(JpegError, match="too few for that size"):
        jpeg_info(data)
    with pytest.raises(JpegError, match="larger than the 8192 px limit"):
        jpeg_info(lying_jpeg(9000, 16), max_side_px=8192)
    assert jpeg_info(tiny_jpeg(1), max_side_px=32).width == 32
    # the floor is one bit per 8x8 block: a 2000x2000 frame needs at least 7813 bytes
    with pytest.raises(JpegError, match="too few"):
        jpeg_info(lying_jpeg(2000, 2000))


def test_frames_with_lying_headers_are_counted_corrupt(make_bag, tmp_path: Path,
                                                      capsys) -> None:
    poses, images = synth_samples(duration_s=2.0)
    liars = {4: lying_jpeg(60000, 60000), 9: lying_jpeg(9000, 24)}
    images = [replace(s, data=liars.get(k, s.data)) for k, s in enumerate(images)]
    bag = make_bag("liar", poses=poses, images=images)
    rc, _text = extract(capsys, tmp_path / "frames", bag)
    row = report_row(tmp_path / "frames")
    assert rc == 0 and row["dropped"]["corrupt_jpeg"] == 2
    assert row["images_read"] == len(images)
    store = open_store(tmp_path / "frames" / "scand")
    sizes = {(int(w), int(h)) for t in store.index["traj_id"]
             for w, h in store.poses(t)[["width", "height"]].to_numpy()}
    assert sizes == {(32, 24)}


def test_profile_image_size_limit(make_bag, tmp_path: Path, capsys) -> None:
    bag = make_bag("b", duration_s=1.0)
    profile = tmp_path / "p.toml"
    profile.write_text('name = "p"\nmax_image_side_px = 16\n[[robots]]\nname = "spot"\n'
                       'image_topics = ["/image_raw/compressed"]\npose_topics = ["/odom"]\n')
    rc, _text = extract(capsys, tmp_path / "frames", bag, "--profile", profile)
    row = report_row(tmp_path / "frames")
    assert rc == 1 and row["dropped"]["corrupt_jpeg"] == row["images_read"] > 0
    assert "16 px limit" in row["first_corrupt"]


def test_decimation_never_spans_a_gap() -> None:
    from gemnav_data.sync import decimate

    t = np.concatenate([np.arange(20) * 50_000_000, 10**18 + np.arange(20) * 50_000_000])
    keep = decimate(t, 20.0, max_gap_ns=1_000_000_000)
    assert keep.all()
