"""gemnav-data audit: shared routes, copied bags, near-duplicate frames; the hash core."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy.fft import dctn

from gemnav_data import phash
from gemnav_data.cli import main

# Synthetic bags under SCAND-style names: two recordings of route AHG-Library (two different
# synthetic worlds: a route leak the frames cannot show), two other routes.
NAMES = ["A_Spot_AHG_Library_Fri_Nov_5_21", "B_Spot_Library_AHG_Sat_Nov_13_90",
         "A_Spot_Union_GDC_Mon_Nov_8_40", "A_Spot_Bass_Rec_Fri_Nov_26_126"]
COPY = "renamed_download_7"          # a re-download of NAMES[2] under another name


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("audit")
    synth = tmp / "synth"
    assert main(["synth", "--out", str(synth), "--profile", "scand-spot", "--bags", "4",
                 "--duration-s", "20", "--seed", "5"]) == 0
    bags = tmp / "bags"
    bags.mkdir()
    for i, name in enumerate(NAMES):
        shutil.copy(synth / f"synth_spot_{i:03d}.bag", bags / f"{name}.bag")
    clean = tmp / "clean"
    assert main(["extract", str(bags), "--corpus", "scand", "--out", str(clean)]) == 0
    copied = tmp / "copied"
    shutil.copytree(clean, copied)
    extra = tmp / "extra"
    extra.mkdir()
    shutil.copy(bags / f"{NAMES[2]}.bag", extra / f"{COPY}.bag")
    assert main(["extract", str(extra), "--corpus", "scand", "--out", str(copied)]) == 0
    return {"clean": clean / "scand", "copied": copied / "scand", "tmp": tmp}


def _build(store: Path, out: Path, val: list[str], split_by: str) -> Path:
    lst = out.with_suffix(".txt")
    lst.write_text("\n".join(val) + "\n")
    assert main(["build", "--frames", str(store), "--out", str(out), "--split-by", split_by,
                 "--val-groups", str(lst), "--quiet"]) == 0
    return out


def _audit(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, dict]:
    capsys.readouterr()
    rc = main(["audit", *args, "--json"])
    return rc, json.loads(capsys.readouterr().out)


def test_clean_route_split_audits_clean(corpus: dict[str, Path], tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    m = _build(corpus["clean"], tmp_path / "m.parquet", ["route:bass_rec"], "route")
    rc, doc = _audit(capsys, str(m), "--frames", str(corpus["clean"].parent))
    r = doc["corpora"][0]
    assert rc == 0 and doc["leak"] is False and r["verdict"] == "clean"
    assert r["routes_in_both_splits"] == [] and r["duplicate_jpegs"] == []
    assert r["near_duplicates"]["val_frames_near"] == 0 and r["near_duplicates"]["val_frames"]
    assert main(["audit", str(m), "--frames", str(corpus["clean"])]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == "verdict: clean"


def test_bag_split_sharing_a_route_is_a_leak(corpus: dict[str, Path], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    m = _build(corpus["clean"], tmp_path / "m.parquet", [NAMES[1]], "bag")
    rc, doc = _audit(capsys, str(m), "--frames", str(corpus["clean"]))
    r = doc["corpora"][0]
    assert rc == 1 and r["routes_in_both_splits"] == ["route:ahg_library"]
    assert r["bags_in_both_splits"] == [] and "1 routes in both splits" in r["verdict"]


def test_copied_bag_is_reported_and_fails(corpus: dict[str, Path], tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    store = corpus["copied"]
    m = _build(store, tmp_path / "m.parquet", [COPY], "route")
    plot = tmp_path / "pairs.png"
    rc, doc = _audit(capsys, str(m), "--frames", str(store), "--plot", str(plot))
    r = doc["corpora"][0]
    assert rc == 1 and doc["leak"] is True and r["bags_without_route"] == [COPY]
    # Byte duplicates, recomputed here with another hash over the files themselves.
    def digests(bag: str) -> set[str]:
        return {hashlib.sha256(p.read_bytes()).hexdigest()
                for p in store.glob(f"{bag}_*/frames/*.jpg")}
    shared = digests(COPY) & digests(NAMES[2])
    assert shared and r["duplicate_jpegs"] == [{"bags": sorted([COPY, NAMES[2]]),
                                                "frames": len(shared)}]
    # One frame per 0.2 s is perceptually hashed: every 4th frame at SCAND's 20 Hz.
    n_copy = sum(int(p.stem) % 4 == 0 for p in store.glob(f"{COPY}_*/frames/*.jpg"))
    nd = r["near_duplicates"]
    assert nd["val_bags"] == {COPY: n_copy} and nd["val_frames_near"] == n_copy
    assert nd["worst"][0]["distance"] == 0
    assert r["identical_poses"] and r["identical_poses"][0]["bags"] == sorted([COPY, NAMES[2]])
    assert plot.stat().st_size > 10_000
    # A plot is never overwritten without --overwrite.
    assert main(["audit", str(m), "--frames", str(store), "--plot", str(plot)]) == 2


def test_two_manifests_of_a_chain_disagreeing_is_a_leak(corpus: dict[str, Path],
                                                        tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    a = _build(corpus["clean"], tmp_path / "a.parquet", ["route:bass_rec"], "route")
    b = _build(corpus["clean"], tmp_path / "b.parquet", ["route:gdc_union"], "route")
    rc, doc = _audit(capsys, str(a), str(b), "--frames", str(corpus["clean"]))
    both = doc["corpora"][0]["bags_in_both_splits"]
    assert rc == 1 and both == sorted([NAMES[2], NAMES[3]])


def test_manifest_without_its_frames_gets_one_line(corpus: dict[str, Path], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    m = _build(corpus["clean"], tmp_path / "m.parquet", ["route:bass_rec"], "route")
    capsys.readouterr()
    assert main(["audit", str(m), "--frames", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "frame store not found" in err
    broken = tmp_path / "broken" / "scand"
    shutil.copytree(corpus["clean"], broken)
    victim = sorted(broken.glob(f"{NAMES[0]}_*/frames/*.jpg"))[3]
    victim.unlink()
    assert main(["audit", str(m), "--frames", str(broken)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(victim) in err and "missing" in err
    other = tmp_path / "other" / "scand"             # a store without the manifest's bags
    shutil.copytree(corpus["clean"], other)
    idx = pq.read_table(other / "index.parquet").to_pandas()
    idx[idx["source_group"] != NAMES[0]].to_parquet(other / "index.parquet")
    assert main(["audit", str(m), "--frames", str(other)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not in the frame store" in err


# --- the hash core, recomputed independently ---------------------------------------------


def reference_hash(img: np.ndarray) -> int:
    """pHash written out again: scipy's orthonormal DCT-II, coefficients [1:9, 1:9], bits
    above their median, first coefficient the most significant bit."""
    coef = dctn(img.astype(np.float64), type=2, norm="ortho")[1:9, 1:9].reshape(-1)
    bits = coef > np.median(coef)
    return int("".join("1" if b else "0" for b in bits), 2)


def test_hash_matches_an_independent_dct() -> None:
    rng = np.random.default_rng(0)
    small = (rng.random((40, 32, 32)) * 255).astype(np.uint8)
    small[:20] = cv2.GaussianBlur(small[:20].transpose(1, 2, 0), (9, 9), 3).transpose(2, 0, 1)
    codes, flat = phash.hash_small(small)
    assert [int(c) for c in codes] == [reference_hash(s) for s in small]
    assert not flat.any()
    assert phash.hash_small(np.full((1, 32, 32), 7, np.uint8))[1].all()


def test_nearest_is_exact_brute_force() -> None:
    rng = np.random.default_rng(1)
    base = rng.integers(0, 2**63, 3000, dtype=np.uint64) ^ rng.integers(0, 2, 3000,
                                                                        dtype=np.uint64)
    base[100] = base[7]                                    # a repeated code
    query = np.concatenate([base[[5, 7, 2999]] ^ np.uint64(0b1011),
                            rng.integers(0, 2**63, 200, dtype=np.uint64)])
    dist, idx = phash.nearest(query, base, workers=2, q_block=17, b_block=300)
    for i, q in enumerate(query):
        d = [bin(int(q) ^ int(b)).count("1") for b in base]
        tied = [j for j, dj in enumerate(d) if dj == min(d)]
        best = min(tied, key=lambda j: (int(base[j]), j))
        assert dist[i] == min(d) and idx[i] == best
    assert dist[:3].tolist() == [3, 3, 3] and idx[1] == 7
    lut = phash._POP8[base.view(np.uint8)].reshape(-1, 8).sum(axis=1)
    assert np.array_equal(phash.popcount(base), lut)


def test_reduced_decode_keeps_the_short_side() -> None:
    assert phash.reduce_flag(640, 480) == cv2.IMREAD_REDUCED_GRAYSCALE_8
    assert phash.reduce_flag(1280, 720) == cv2.IMREAD_REDUCED_GRAYSCALE_8
    assert phash.reduce_flag(160, 120) == cv2.IMREAD_REDUCED_GRAYSCALE_2
    assert phash.reduce_flag(96, 54) == cv2.IMREAD_GRAYSCALE


def test_val_only_manifest_has_no_train_frames_to_match(corpus: dict[str, Path],
                                                        tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    m = tmp_path / "m.parquet"
    assert main(["build", "--frames", str(corpus["clean"]), "--out", str(m), "--val-only",
                 "--quiet"]) == 0
    rc, doc = _audit(capsys, str(m), "--frames", str(corpus["clean"]))
    nd = doc["corpora"][0]["near_duplicates"]
    assert rc == 0 and nd["train_frames"] == 0 and nd["worst"] == [] and nd["val_frames"] > 0
