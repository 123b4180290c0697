"""``extract --engine ray`` on a two-node local Ray cluster: the same bytes as ``--engine local``.

Skips only when Ray is absent (the extra `ray`; .ci/run installs it).
"""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest

from gemnav_data.cli import main
from gemnav_data.synthetic.bagwrite import ImageSample, PoseSample


def _bag(make_bag, name: str, n: int, seed: int) -> Path:
    from conftest import T0_NS, tiny_jpeg

    poses = [PoseSample(T0_NS + i * 20_000_000 + 5, T0_NS + i * 20_000_000,
                        (0.02 * i * (1 + seed), 0.01 * i, 0.0), (0.0, 0.0, 0.0, 1.0))
             for i in range(3 * n)]
    images = [ImageSample(T0_NS + i * 50_000_000 + 9, T0_NS + i * 50_000_000 + 1,
                          tiny_jpeg(i + seed)) for i in range(n)]
    return make_bag(name, "ros1", poses=poses, images=images)


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != ".gemnav-lock"}


@pytest.mark.slow
def test_ray_two_nodes_same_bytes_as_local(make_bag, tmp_path: Path, capsys) -> None:
    pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    bags = [_bag(make_bag, f"b{k}", 20 + 5 * k, k) for k in range(3)]
    broken = tmp_path / "broken.bag"
    broken.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 64)
    args = [*map(str, bags), str(broken), "--corpus", "scand"]
    assert main(["extract", *args, "--out", str(tmp_path / "local"), "--workers", "1"]) == 1
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        rc = main(["extract", *args, "--out", str(tmp_path / "ray"), "--engine", "ray",
                   "--ray-address", cluster.address])
    finally:
        cluster.shutdown()
    err = capsys.readouterr().err
    assert rc == 1  # the broken bag is skipped, the others extracted, as locally
    assert "extract [ray]: 4/4 recordings done" in err
    local, ray = _tree(tmp_path / "local" / "scand"), _tree(tmp_path / "ray" / "scand")
    assert sorted(local) == sorted(ray) and len(local) > 20
    assert local == ray  # poses, index, report, markers, JPEG bytes


def test_ray_address_that_does_not_answer(make_bag, tmp_path: Path, capsys) -> None:
    pytest.importorskip("ray")
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    bag = _bag(make_bag, "b", 10, 0)
    t0 = time.monotonic()
    rc = main(["extract", str(bag), "--corpus", "scand", "--out", str(tmp_path / "f"),
               "--engine", "ray", "--ray-address", f"127.0.0.1:{port}"])
    assert time.monotonic() - t0 < 30
    err = capsys.readouterr().err
    assert rc == 1 and f"--ray-address 127.0.0.1:{port}: no Ray head answers there" in err
    rc = main(["extract", str(bag), "--corpus", "scand", "--out", str(tmp_path / "f"),
               "--ray-address", "10.0.0.1:6379"])
    assert rc == 2 and "--ray-address needs --engine ray" in capsys.readouterr().err
    rc = main(["extract", str(bag), "--corpus", "scand", "--out", str(tmp_path / "f"),
               "--engine", "ray", "--ray-address", "nonsense"])
    assert rc == 2 and "expected HOST:PORT" in capsys.readouterr().err
