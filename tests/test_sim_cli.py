"""``gemnav-sim`` end to end: outputs, the summary recomputed from episodes.parquet, bad input.

The summary is recomputed here with plain pandas from ``DIR/episodes.parquet``, and the
per-episode distances from its ``path_xy`` column and the episode file's goals, without the
simulator's helpers.
"""

# Fixtures imported from a shared module are redefined as test arguments by design.
# ruff: noqa: F811

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from eval_fixtures import run_h0  # noqa: F401
from model_fixtures import data_dir, tiny_dir  # noqa: F401

from gemnav_data.synthetic.closedloop import SimConfig, run_episode
from gemnav_data.synthetic.episodes import EpisodeConfig, read_episodes, records
from gemnav_model.sim import AdapterPolicy, main


@pytest.fixture(scope="module")
def episodes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "e.parquet"
    assert main(["episodes", "--seed", "5", "--n", "9", "--out", str(out)]) == 0
    return out


def _recompute(group: pd.DataFrame) -> dict[str, Any]:
    n = len(group)
    return {
        "n": n,
        **{o: int((group.outcome == o).sum()) for o in ("stop", "partial", "miss")},
        **{f"{o}_rate": float((group.outcome == o).mean()) for o in ("stop", "partial", "miss")},
        "collisions": int(group.collided.sum()),
        "invalid_outputs": int(group.n_invalid.sum()),
        "time_mean": float(group.time_s.mean()),
        "final_mean": float(group.final_dist_m.mean()),
        "nearest_mean": float(group.nearest_dist_m.mean()),
        "path_std": float(group.path_length_m.std(ddof=1)) if n > 1 else 0.0,
        "spl": float(group.spl.mean()),
    }


def _from_summary(g: dict[str, Any]) -> dict[str, Any]:
    return {
        "n": g["n"], **{o: g[o] for o in ("stop", "partial", "miss")},
        **{f"{o}_rate": g[f"{o}_rate"] for o in ("stop", "partial", "miss")},
        "collisions": g["collisions"], "invalid_outputs": g["invalid_outputs"],
        "time_mean": g["time_s"]["mean"], "final_mean": g["final_dist_m"]["mean"],
        "nearest_mean": g["nearest_dist_m"]["mean"], "path_std": g["path_length_m"]["std"],
        "spl": g["spl"],
    }


@pytest.mark.parametrize("policy", ["random", "oracle"])
def test_summary_recomputes_from_episodes_parquet(episodes: Path, tmp_path: Path,
                                                  policy: str, capsys: Any) -> None:
    out = tmp_path / policy
    assert main(["run", "--episodes", str(episodes), "--policy", policy, "--out", str(out),
                 "--plot"]) == 0
    for name in ("episodes.parquet", "summary.json", "summary.md", "paths.png",
                 "episode_000.mp4"):
        assert (out / name).stat().st_size > 0, name
    res = pd.read_parquet(out / "episodes.parquet")
    summary = json.loads((out / "summary.json").read_text())
    assert _from_summary(summary["overall"]) == pytest.approx(_recompute(res))
    for m, group in res.groupby("modality"):
        assert _from_summary(summary["modality"][str(m)]) == pytest.approx(_recompute(group))
    # Distances and lengths from the driven path itself.
    eps = pd.read_parquet(episodes).set_index("episode")
    for row in res.itertuples():
        path = np.asarray(row.path_xy, np.float64).reshape(-1, 2)
        goal = eps.loc[row.episode, ["goal_x_m", "goal_y_m"]].to_numpy(np.float64)
        d = np.sqrt(((path - goal) ** 2).sum(axis=1))
        assert row.final_dist_m == pytest.approx(d[-1], abs=1e-5)
        assert row.nearest_dist_m == pytest.approx(d.min(), abs=1e-5)
        steps = np.sqrt((np.diff(path, axis=0) ** 2).sum(axis=1)).sum()
        assert row.path_length_m == pytest.approx(steps, abs=1e-3)
        assert row.time_s == pytest.approx((len(path) - 1) * 0.05)
    md = (out / "summary.md").read_text()
    assert "SR (stop/partial/miss)" in md and f"| all | {policy} |" in md
    if policy == "oracle":
        assert summary["overall"]["stop"] == summary["overall"]["n"]
    table = capsys.readouterr().out
    assert f"| all | {policy} | {summary['overall']['stop']}/" in table
    # Same inputs, same outputs.
    again = tmp_path / f"{policy}_again"
    assert main(["run", "--episodes", str(episodes), "--policy", policy, "--out",
                 str(again)]) == 0
    assert (again / "episodes.parquet").read_bytes() == (out / "episodes.parquet").read_bytes()


def test_run_refuses_an_episode_file_of_another_seed_and_a_used_out(
        episodes: Path, tmp_path: Path, capsys: Any) -> None:
    out = tmp_path / "o"
    assert main(["run", "--episodes", str(episodes), "--policy", "straight", "--seed", "6",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "episodes of seed 5, --seed 6 expected" in err and err.count("\n") == 1
    assert not out.exists()
    out.mkdir()
    (out / "mine.txt").write_text("user file")
    assert main(["run", "--episodes", str(episodes), "--policy", "straight", "--out",
                 str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err and (out / "mine.txt").exists()


def test_invalid_text_from_a_real_policy_is_counted_and_the_robot_holds(
        episodes: Path, tiny_dir: Path) -> None:
    """The untrained tiny model writes text that is no answer: every query is invalid."""
    from gemnav_model.policy import Policy

    df, meta, world = read_episodes(episodes)
    policy = AdapterPolicy(Policy.load(tiny_dir, compile=False))
    seen: list[Any] = []
    res = run_episode(world, EpisodeConfig(**meta["config"]), records(df)[0], policy,
                      SimConfig(time_limit_s=2.0), on_query=seen.append)
    assert [a.kind for a in seen] == ["invalid"] * 4 and all(a.raw_text for a in seen)
    assert res.row["n_invalid"] == 4 and res.row["n_queries"] == 4
    assert res.row["path_length_m"] == 0.0 and res.row["outcome"] == "miss"


def test_adapter_for_another_model_is_refused_before_any_episode(
        episodes: Path, run_h0: Path, tmp_path: Path, capsys: Any) -> None:
    from gemnav_model.tiny import make_tiny

    other = make_tiny(tmp_path / "other", seed=1)
    out = tmp_path / "o"
    assert main(["run", "--episodes", str(episodes), "--policy", "adapter", "--adapter",
                 str(run_h0), "--model", str(other), "--out", str(out)]) == 2
    cap = capsys.readouterr()
    assert "fingerprint" in cap.err and str(run_h0) in cap.err
    assert "episode" not in cap.out and not (out / "episodes.parquet").exists()


def test_adapter_runs_closed_loop(episodes: Path, run_h0: Path, tmp_path: Path) -> None:
    out = tmp_path / "a"
    assert main(["run", "--episodes", str(episodes), "--policy", "adapter", "--adapter",
                 str(run_h0), "--out", str(out), "--limit", "2", "--time-limit-s", "3"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["overall"]["n"] == 2
    assert summary["gemnav_sim_run"]["history"] == 0
    assert summary["overall"]["queries"] >= 2
