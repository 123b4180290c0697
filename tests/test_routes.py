"""Route-disjoint splits: split groups derived from SCAND-style bag names."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from manifest_fixtures import Traj, walk, write_store

from gemnav_data.cli import main
from gemnav_data.errors import GemNavDataError
from gemnav_data.profiles import profile_from_dict

# Two recordings of one route in each direction, by both robots, on different days, plus
# other routes and a bag whose name is not SCAND-style.
BAGS = [
    "A_Spot_AHG_Library_Fri_Nov_5_21", "B_Spot_Library_AHG_Sat_Nov_13_90",
    "C_Jackal_ahg_library_Tue_Nov_9_30",
    "A_Spot_Union_GDC_Mon_Nov_8_40", "A_Spot_GDC_Union_Wed_Nov_10_61",
    "A_Spot_Bass_Rec_Fri_Nov_26_126", "B_Spot_Rec_Bass_Sat_Nov_27_130",
    "A_Spot_Thompson_Butler_Sat_Nov_13_93", "D_Spot_Speedway_Nueces_Fri_Oct_29_11",
    "A_Spot_Fountain_Parlin_Thu_Nov_4_16", "A_Spot_Parlin_Fountain_Thu_Nov_4_17",
    "A_Spot_Rapid_Union_Fri_Nov_26_138", "odd_recording_7",
]


def independent_route(bag: str) -> str:
    """The route of a SCAND-style name, written without the implementation's regex: field 3
    and 4 of the underscore-separated name, case-folded and sorted; else the bag itself."""
    parts = bag.split("_")
    days = {"Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun"}
    if len(parts) == 8 and parts[0] in "ABCD" and parts[1] in ("Spot", "Jackal") \
            and parts[4] in days:
        a, b = sorted((parts[2].lower(), parts[3].lower()))
        return f"route:{a}_{b}"
    return bag


def independent_u(group: str, seed: int) -> float:
    return int(hashlib.sha256(f"{seed}:{group}".encode()).hexdigest()[:16], 16) / 2.0**64


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rng = np.random.default_rng(4)
    trajs: list[Traj] = []
    for bag in BAGS:
        for s in range(2):
            x, y, yaw = walk(rng, 260)
            trajs.append((f"{bag}_{s:03d}", bag, x, y, yaw))
    return write_store(tmp_path_factory.mktemp("frames") / "scand", trajs, images=False)


def _split_of_bags(manifest: Path) -> dict[str, set[str]]:
    df = pq.read_table(manifest, columns=["traj_id", "split"]).to_pandas()
    df["bag"] = df["traj_id"].str.rsplit("_", n=1).str[0]
    return {b: set(g["split"]) for b, g in df.groupby("bag")}


@pytest.mark.parametrize("split_seed", [0, 3, 11])
def test_route_split_puts_every_recording_of_a_route_in_one_split(
        store: Path, tmp_path: Path, split_seed: int) -> None:
    out = tmp_path / "m.parquet"
    assert main(["build", "--frames", str(store), "--out", str(out), "--split-by", "route",
                 "--val-frac", "0.3", "--split-seed", str(split_seed), "--quiet"]) == 0
    split_of = _split_of_bags(out)
    route_splits: dict[str, set[str]] = {}
    for bag, s in split_of.items():
        assert len(s) == 1
        route_splits.setdefault(independent_route(bag), set()).update(s)
    for route, s in route_splits.items():
        expected = "val" if independent_u(route, split_seed) < 0.3 else "train"
        assert s == {expected}, route
    # AHG_Library was recorded three times, in both directions and by two name spellings.
    ahg = {b for b in BAGS if independent_route(b) == "route:ahg_library"}
    assert len(ahg) == 3 and len(set.union(*(split_of[b] for b in ahg))) == 1
    meta = json.loads(pq.read_schema(out).metadata[b"gemnav"])
    block = meta["split"]
    assert block["split_by"] == "route"
    assert block["unmatched_bags"] == 1 and block["unmatched_bag_names"] == ["odd_recording_7"]
    assert block["group_of_bag"] == {b: independent_route(b) for b in BAGS}
    assert main(["validate", str(out), "--frames", str(store), "--poses-only"]) == 0


def test_bag_split_can_straddle_a_route_and_route_split_cannot(store: Path,
                                                              tmp_path: Path) -> None:
    """Under --split-by bag some seed puts one route in both splits (the leak the route rule
    closes); under route no seed does."""
    straddles = 0
    for seed in range(3):
        out = tmp_path / f"b{seed}.parquet"
        assert main(["build", "--frames", str(store), "--out", str(out), "--val-frac", "0.3",
                     "--split-seed", str(seed), "--quiet"]) == 0
        per_route: dict[str, set[str]] = {}
        for bag, s in _split_of_bags(out).items():
            per_route.setdefault(independent_route(bag), set()).update(s)
        straddles += sum(len(s) > 1 for s in per_route.values())
    assert straddles > 0


def test_val_list_of_routes_pins_the_split(store: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    val = tmp_path / "val.txt"
    assert main(["split", "--frames", str(store), "--split-by", "route", "--val-frac", "0.2",
                 "--out", str(val)]) == 0
    names = [ln for ln in val.read_text().splitlines() if ln and not ln.startswith("#")]
    assert names and all(n in {independent_route(b) for b in BAGS} for n in names)
    assert "split_by route" in val.read_text()
    out = tmp_path / "m.parquet"
    assert main(["build", "--frames", str(store), "--out", str(out), "--split-by", "route",
                 "--val-groups", str(val), "--quiet"]) == 0
    for bag, s in _split_of_bags(out).items():
        assert s == {"val" if independent_route(bag) in names else "train"}
    assert main(["validate", str(out), "--frames", str(store), "--poses-only"]) == 0
    # A route list read by a bag-split build names the mismatch.
    capsys.readouterr()
    assert main(["build", "--frames", str(store), "--out", str(tmp_path / "x.parquet"),
                 "--val-groups", str(val), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--split-by bag" in err


def test_edited_route_split_fails_validate(store: Path, tmp_path: Path) -> None:
    """Move one bag of a multi-bag route to the other split: validate must fail."""
    out = tmp_path / "m.parquet"
    assert main(["build", "--frames", str(store), "--out", str(out), "--split-by", "route",
                 "--val-frac", "0.3", "--quiet"]) == 0
    table = pq.read_table(out)
    traj = np.asarray(table.column("traj_id").to_pylist())
    split = np.asarray(table.column("split").to_pylist())
    moved = np.char.startswith(traj.astype(str), "B_Spot_Library_AHG")
    assert moved.any()
    split[moved] = np.where(split[moved] == "val", "train", "val")
    bad = tmp_path / "bad.parquet"
    edited = table.set_column(table.schema.get_field_index("split"), "split",
                              pa.array(split.tolist(), pa.string()))
    pq.write_table(edited, bad)
    assert main(["validate", str(bad), "--frames", str(store), "--poses-only"]) == 1


def test_profile_regex_without_the_named_group_is_one_line() -> None:
    raw = {"name": "x", "robots": [{"name": "r", "image_topics": ["/i"], "pose_topics": ["/p"]}],
           "split_group": r"[A-D]_(\w+)_(\w+)"}
    with pytest.raises(GemNavDataError) as err:
        profile_from_dict(raw, source="my.toml")
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("my.toml:") and "(?P<route>" in msg
    raw["split_group"] = "(?P<from>"
    with pytest.raises(GemNavDataError, match="not a valid regex"):
        profile_from_dict(raw, source="my.toml")


def test_route_split_needs_a_profile_with_split_group(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(0)
    x, y, yaw = walk(rng, 200)
    root = write_store(tmp_path / "tokenwalker", [("a_000", "a", x, y, yaw)], images=False)
    assert main(["build", "--frames", str(root), "--out", str(tmp_path / "m.parquet"),
                 "--split-by", "route"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "defines no split_group" in err
