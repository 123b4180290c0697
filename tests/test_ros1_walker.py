"""The fast ROS1 chunk walker (bags._ros1_chunks) against rosbags' own readers.

The walker reads rosbags' private parse state (``Reader.chunk_infos``, ``.chunks``, ``.bio``
and the fields of their entries). pyproject.toml pins rosbags to the minor series it was
tested with; these tests fail loudly, naming what moved, if an upgrade changes any of it, and
check that the walker yields exactly the messages rosbags' AnyReader yields, on real bags
(tests/data/rosbagjs) and on written ones (each chunk compression).
"""

from __future__ import annotations

import re
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from conftest import DATA
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Reader

from gemnav_data.bags import _ros1_chunks

REAL = ["example.bag", "example-lz4.bag", "example-bz2.bag", "example-unsorted-chunks.bag"]


def _pin() -> str:
    """The rosbags requirement as pyproject.toml writes it."""
    project = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    return next(r for r in project["project"]["dependencies"] if r.startswith("rosbags"))


def test_rosbags_version_is_the_pinned_one() -> None:
    req = _pin()
    bounds = dict(re.findall(r"(>=|<)\s*(\d+\.\d+)", req))
    assert set(bounds) == {">=", "<"}, f"pin rosbags to one tested series (>=X.Y,<X.Z): {req!r}"
    lo, hi = (tuple(int(x) for x in bounds[k].split(".")) for k in (">=", "<"))
    have = tuple(int(x) for x in metadata.version("rosbags").split(".")[:2])
    assert lo <= have < hi, f"rosbags {metadata.version('rosbags')} is outside the pin {req}"


def test_private_internals_the_walker_reads_are_there() -> None:
    """If this fails, rosbags changed its ROS1 reader: update bags._ros1_chunks (and the pin)."""
    with Reader(DATA / "rosbagjs" / "example-lz4.bag") as reader:
        for attr in ("chunk_infos", "chunks", "bio", "connections"):
            assert hasattr(reader, attr), f"rosbags.rosbag1.Reader lost .{attr}"
        assert reader.chunk_infos, "no chunk_infos parsed"
        info = reader.chunk_infos[0]
        for attr in ("pos", "connection_counts"):
            assert hasattr(info, attr), f"rosbags ChunkInfo lost .{attr}"
        assert isinstance(info.connection_counts, dict)
        chunk = reader.chunks[info.pos]  # keyed by the chunk's file position
        for attr in ("datapos", "datasize", "decompressor"):
            assert hasattr(chunk, attr), f"rosbags Chunk lost .{attr}"
        assert callable(chunk.decompressor) and hasattr(reader.bio, "seek")
        assert _ros1_chunks(reader, list(reader.connections)) is not None


def _walker(path: Path) -> list[tuple[str, int, bytes]]:
    with Reader(path) as reader:
        walk = _ros1_chunks(reader, list(reader.connections))
        assert walk is not None
        return sorted((c.topic, t, bytes(raw)) for c, t, raw in walk)


def _anyreader(path: Path) -> list[tuple[str, int, bytes]]:
    with AnyReader([path]) as reader:
        return sorted((c.topic, t, bytes(raw)) for c, t, raw in reader.messages())


@pytest.mark.parametrize("name", REAL)
def test_walker_equals_anyreader_on_real_bags(name: str) -> None:
    path = DATA / "rosbagjs" / name
    got, want = _walker(path), _anyreader(path)
    assert len(want) > 0 and got == want


@pytest.mark.parametrize("compression", [None, "lz4", "bz2"])
def test_walker_equals_anyreader_on_written_bags(make_bag, compression: str | None) -> None:
    path = make_bag("w", "ros1", compression=compression)
    got, want = _walker(path), _anyreader(path)
    assert {t for t, _, _ in want} == {"/image_raw/compressed", "/odom"} and got == want


def test_walker_reads_only_the_connections_asked_for() -> None:
    path = DATA / "rosbagjs" / "example.bag"
    with Reader(path) as reader:
        conns = [c for c in reader.connections if c.topic == "/turtle1/cmd_vel"]
        walk = _ros1_chunks(reader, conns)
        assert walk is not None
        got = sorted((c.topic, t, bytes(raw)) for c, t, raw in walk)
    assert got == [m for m in _anyreader(path) if m[0] == "/turtle1/cmd_vel"] and got
