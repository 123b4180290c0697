"""gemnav-eval end to end on the tiny manifests, frame store, checkpoint and trained adapters."""

# Fixtures imported from a shared module are redefined as test arguments by design.
# ruff: noqa: F811

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import pytest
from eval_fixtures import run_h0, run_h2  # noqa: F401
from model_fixtures import data_dir, tiny_dir, write_frame_store, write_test_manifest  # noqa: F401

from gemnav_data.manifest import read_manifest
from gemnav_model.dataset import ManifestDataset
from gemnav_model.evaluate import SetResult, main, set_metrics
from gemnav_model.generation import Prediction
from gemnav_model.images import decode_view, prepare_view
from gemnav_model.policy import Policy
from gemnav_model.tokens import HALF_BIN_M, snap

GROUPS = ("pose", "ego+pose", "ego", "combined")
_OUT: dict[str, Path] = {}


def _args(data: Path, out: Path, *extra: str, manifest: str = "m_h0") -> list[str]:
    return [
        "--manifest",
        str(data / "manifests" / f"{manifest}.parquet"),
        "--frames",
        str(data / "frames"),
        "--out",
        str(out),
        "--quiet",
        *extra,
    ]


@pytest.fixture(scope="module")
def eval_out(run_h0: Path, data_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One call: the adapter on the h=0 manifest (in-distribution), the h=2 one as OOD set."""
    out = tmp_path_factory.mktemp("eval") / "out"
    argv = _args(
        data_dir,
        out,
        "--adapter",
        str(run_h0),
        "--plot",
        "--manifest-ood",
        str(data_dir / "manifests" / "m_h2.parquet"),
        "--frames-ood",
        str(data_dir / "frames" / "synth"),
    )
    assert main(argv) == 0
    return out


def test_cli_writes_metrics_table_predictions_and_plot(eval_out: Path, data_dir: Path) -> None:
    m = json.loads((eval_out / "metrics.json").read_text())
    assert set(m["sets"]) == {"in_distribution", "ood"}
    assert m["decode_modes"] == ["continuous", "snapped"] and m["history"] == 0
    df, _ = read_manifest(data_dir / "manifests" / "m_h0.parquet")
    n_eval = int(df["eval_subset"].sum())
    preds = pd.read_parquet(eval_out / "predictions.parquet")
    assert len(preds) == 2 * 2 * n_eval  # two sets, two decode modes
    for name, s in m["sets"].items():
        assert s["n_rows"] == n_eval and s["selection"] == "eval_subset"
        for mode in ("continuous", "snapped"):
            groups = s["decode"][mode]
            assert set(groups) == set(GROUPS)
            for g in groups.values():
                for key in (
                    "ade_m",
                    "fde_m",
                    "decode_rate",
                    "n",
                    "stop_accuracy",
                    "unreachable_accuracy",
                    "spurious_stop_rate",
                    "missed_stop_rate",
                ):
                    assert key in g
            assert groups["combined"]["n"] == sum(groups[k]["n"] for k in GROUPS[:3]) == n_eval
            rows = preds[(preds["set"] == name) & (preds["decode"] == mode)]
            # Parse failures are counted in the decode rate, not raised.
            valid = (rows["pred_target"] != "invalid").mean()
            assert groups["combined"]["decode_rate"] == pytest.approx(valid)
    # The trained fixture adapter decodes real trajectories: the waypoint path runs on model
    # output, and ADE/FDE are finite numbers, not n/a.
    comb = m["sets"]["in_distribution"]["decode"]["continuous"]["combined"]
    assert comb["decode_rate"] > 0 and (preds["pred_target"] == "trajectory").any()
    for mode in ("continuous", "snapped"):
        c = m["sets"]["in_distribution"]["decode"][mode]["combined"]
        assert np.isfinite(c["ade_m"]) and np.isfinite(c["fde_m"]) and 0 < c["ade_m"] < 30
    assert set(preds["sample_id"]) == set(df.loc[df["eval_subset"], "sample_id"])
    for _, r in preds.iterrows():
        assert (r["pred_waypoints"] is None) == (r["pred_target"] != "trajectory")
        assert 1 <= len(r["raw_tokens"]) <= 18
    md = (eval_out / "metrics.md").read_text()
    assert "| Split | Decode | Pose | Ego+Pose | Ego | Combined | Stop Accuracy |" in md
    assert "Out-of-distribution (synth)" in md
    for name in ("in_distribution", "ood"):
        png = (eval_out / f"predictions_{name}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def _compare_policy_with_evaluator(
    policy: Policy, preds: pd.DataFrame, df: pd.DataFrame, frames: Path, jpeg: bool
) -> list[str]:
    """Policy.step on each non-flipped row's camera frames == the evaluator's recorded output.

    ``jpeg``: frames go in as JPEG bytes (current) and a JPEG path (goal), the decode training
    uses; otherwise as arrays from cv2.imread. Returns the kinds compared."""
    preds = preds[(preds["decode"] == "continuous")].set_index("sample_id")
    rows = df[df["eval_subset"] & ~df["flip"]]  # the evaluator mirrors flip rows; a robot never
    assert len(rows) >= 2
    kinds = []
    for _, r in rows.iterrows():

        def frame(traj: str, t: int, as_path: bool = False) -> Any:
            path = frames / traj / "frames" / f"{t:06d}.jpg"
            if not jpeg:
                return cv2.imread(str(path))
            return path if as_path else path.read_bytes()

        image_goal = r["modality"] in (5, 6)
        out = policy.step(
            frame(r["traj_id"], r["t"]),
            goal_image=frame(r["goal_traj_id"], r["goal_t"], as_path=True) if image_goal else None,
            goal_xy=r["goal_xy"] if r["modality"] in (4, 5) else None,
        )
        want = preds.loc[r["sample_id"]]
        assert out.raw_tokens == tuple(want["raw_tokens"])
        assert out.kind == want["pred_target"] and out.modality == r["modality"]
        if want["pred_waypoints"] is None:
            assert out.waypoints_m is None
        else:
            np.testing.assert_allclose(
                out.waypoints_m.reshape(-1), want["pred_waypoints"], atol=1e-5
            )
        kinds.append(out.kind)
    return kinds


def test_policy_step_equals_evaluator_row(eval_out: Path, run_h0: Path, data_dir: Path) -> None:
    """A robot feeding the same camera frames gets what the evaluator recorded for the row."""
    df, _ = read_manifest(data_dir / "manifests" / "m_h0.parquet")
    preds = pd.read_parquet(eval_out / "predictions.parquet")
    preds = preds[preds["set"] == "in_distribution"]
    policy = Policy.load(adapter_dir=run_h0, compile=False)
    # 96x64 frames: no reduced decode, so raw arrays and JPEG bytes give the same views.
    frames = data_dir / "frames" / "synth"
    for jpeg in (False, True):
        kinds = _compare_policy_with_evaluator(policy, preds, df, frames, jpeg)
        assert "trajectory" in kinds  # real decoded waypoints compared, not only failures


@pytest.fixture(scope="module")
def camera_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1280x720 frame store (the SCAND Spot size) and an h = 0 manifest over it."""
    root = tmp_path_factory.mktemp("camera")
    write_frame_store(root / "frames", corpus="cam", seed=5, width=1280, height=720)
    write_test_manifest(root / "m_cam.parquet", history=0, corpus="cam", seed=0)
    return root


def test_policy_jpeg_input_equals_evaluator_on_1280x720_frames(
    camera_data: Path, run_h0: Path, tmp_path: Path
) -> None:
    """On camera-sized frames training and the evaluator decode JPEGs at reduced scale; a
    policy given the JPEG bytes (or path) decodes them the same way and agrees token for token."""
    out = tmp_path / "cam_eval"
    manifest = camera_data / "m_cam.parquet"
    argv = ["--manifest", str(manifest), "--frames", str(camera_data / "frames"), "--out", str(out)]
    assert main([*argv, "--adapter", str(run_h0), "--quiet", "--decode", "continuous"]) == 0
    df, _ = read_manifest(manifest)
    frames = camera_data / "frames" / "cam"
    # The reduced decode is in play: a full-resolution decode + prepare_view (what a raw array
    # gets) differs from it, so only the JPEG entry can reproduce the evaluator's pixels.
    data = (frames / "traj00" / "frames" / "000003.jpg").read_bytes()
    full = prepare_view(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR))
    diff = np.abs(decode_view(data).astype(int) - full.astype(int))
    assert 0 < diff.max() <= 8
    policy = Policy.load(adapter_dir=run_h0, compile=False)
    kinds = _compare_policy_with_evaluator(
        policy, pd.read_parquet(out / "predictions.parquet"), df, frames, jpeg=True
    )
    assert "trajectory" in kinds


def test_untrained_baseline_is_reported(tiny_dir: Path, data_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "base"
    assert (
        main(_args(data_dir, out, "--model", str(tiny_dir), "--decode", "snapped", "--limit", "3"))
        == 0
    )
    m = json.loads((out / "metrics.json").read_text())
    assert m["untrained_baseline"] and m["adapter"] is None and m["decode_modes"] == ["snapped"]
    comb = m["sets"]["in_distribution"]["decode"]["snapped"]["combined"]
    assert comb["n"] == 3 and 0.0 <= comb["decode_rate"] <= 1.0
    assert len(pd.read_parquet(out / "predictions.parquet")) == 3


def test_unmatched_history_window(
    run_h2: Path,
    data_dir: Path,
    tmp_path: Path,
    tiny_dir: Path,
) -> None:
    """An h = 2 adapter evaluated with single-frame input, and the history indices recomputed."""
    out = tmp_path / "h2_as_h0"
    assert (
        main(
            _args(
                data_dir,
                out,
                "--adapter",
                str(run_h2),
                "--history",
                "0",
                "--limit",
                "2",
                manifest="m_h2",
            )
        )
        == 0
    )
    m = json.loads((out / "metrics.json").read_text())
    assert (m["history"], m["trained_history"]) == (0, 2)

    from gemnav_model.loading import load_processor
    from gemnav_model.tokens import TokenMap

    proc = load_processor(tiny_dir)
    ds = ManifestDataset(
        data_dir / "manifests" / "m_h0.parquet",
        data_dir / "frames",
        proc,
        TokenMap.from_tokenizer(proc.tokenizer),
        split=None,
    )
    ds.use_history_window(2)
    for t, hist in zip(ds.t, ds.hist, strict=True):
        assert hist.tolist() == [max(int(t) - 2, 0), max(int(t) - 1, 0)]
    assert len(ds.prompt_inputs(0).history_views) == 2


def test_set_metrics_joins_rows_and_truth(tiny_dir: Path, data_dir: Path) -> None:
    """Predictions equal to the snapped truth give ADE within the bin error, in row order."""
    from gemnav_model.loading import load_processor
    from gemnav_model.tokens import TokenMap

    proc = load_processor(tiny_dir)
    ds = ManifestDataset(
        data_dir / "manifests" / "m_h0.parquet",
        data_dir / "frames",
        proc,
        TokenMap.from_tokenizer(proc.tokenizer),
        split=None,
    )
    rows = np.arange(len(ds.t))
    preds = [
        Prediction(str(ds.target[i]), (1,), snap(ds.waypoints[i]), ds.waypoints[i].copy())
        if ds.target[i] == "trajectory"
        else Prediction(str(ds.target[i]), (1,), None, None)
        for i in rows
    ]
    res = SetResult("in_distribution", ds, rows, preds, "all")
    m = set_metrics(res, ["continuous", "snapped"])
    assert m["continuous"]["combined"]["ade_m"] == pytest.approx(0.0, abs=1e-9)
    assert 0 < m["snapped"]["combined"]["ade_m"] <= HALF_BIN_M * np.sqrt(2)
    assert m["snapped"]["combined"]["decode_rate"] == 1.0
    assert m["snapped"]["combined"]["stop_accuracy"] == 1.0
    assert m["snapped"]["combined"]["unreachable_accuracy"] == 1.0


def test_selection_and_usage_errors(
    run_h0: Path,
    data_dir: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "sel"
    assert (
        main(
            _args(
                data_dir,
                out,
                "--adapter",
                str(run_h0),
                "--split",
                "train",
                "--limit",
                "3",
                "--decode",
                "continuous",
            )
        )
        == 0
    )
    m = json.loads((out / "metrics.json").read_text())
    sel = m["sets"]["in_distribution"]["selection"]
    assert sel.startswith("split=train, seeded sample of 3 balanced across modalities and robots")
    # One row of each goal modality (the train split holds all three), not the file's first 3.
    preds = pd.read_parquet(out / "predictions.parquet")
    assert sorted(preds["modality"].tolist()) == [4, 5, 6]
    assert main(_args(data_dir, out, "--adapter", str(run_h0))) == 2
    assert "already holds metrics.json" in capsys.readouterr().err
    assert main(_args(data_dir, tmp_path / "v", "--adapter", str(run_h0), "--split", "val")) == 2
    assert "no rows in split=val" in capsys.readouterr().err
    assert main(_args(data_dir, tmp_path / "n")) == 2
    assert "give --adapter" in capsys.readouterr().err
    assert (
        main(
            _args(data_dir, tmp_path / "o", "--adapter", str(run_h0), "--manifest-ood", "x.parquet")
        )
        == 2
    )
    assert "go together" in capsys.readouterr().err


def test_out_folder_with_user_files_needs_overwrite(
    run_h0: Path, data_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.md").write_text("my notes")
    (out / "predictions.parquet").write_text("not ours")
    argv = _args(data_dir, out, "--adapter", str(run_h0), "--limit", "1")
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"--out {out} is not empty and is not a gemnav-eval folder" in err
    assert "notes.md" in err and "--overwrite" in err
    assert (out / "predictions.parquet").read_text() == "not ours"
    assert sorted(p.name for p in out.iterdir()) == ["notes.md", "predictions.parquet"]
    assert main([*argv, "--overwrite"]) == 0
    assert (out / "notes.md").read_text() == "my notes"  # --overwrite replaces only our files
    assert len(pd.read_parquet(out / "predictions.parquet")) == 2


def test_balanced_sample_is_seeded_and_balanced() -> None:
    """Counted independently: with every group large enough, group sizes differ by at most 1;
    a small group gives all its rows and the rest is shared; same seed, same rows."""
    from gemnav_model.evaluate import balanced_sample

    strata = np.array(["a"] * 50 + ["b"] * 30 + ["c"] * 2, dtype=object)
    pick = balanced_sample(strata, 24, seed=0)
    counts = {k: int((strata[pick] == k).sum()) for k in "abc"}
    assert counts == {"a": 11, "b": 11, "c": 2}
    assert len(set(pick.tolist())) == 24 and np.all(np.diff(pick) > 0)
    assert np.array_equal(pick, balanced_sample(strata, 24, seed=0))
    assert not np.array_equal(pick, balanced_sample(strata, 24, seed=1))
    assert balanced_sample(strata, 500, seed=0).tolist() == list(range(82))
