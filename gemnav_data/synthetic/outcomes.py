"""Closed-loop outcomes as the paper's deployment tables count them, and their summaries.

Per episode (:func:`classify`):

- ``stop``: the policy emitted ``<goal_reached>`` within ``success_m`` (1 m) of the goal;
- ``partial``: it came within ``success_m`` at some time but did not stop there (drove past,
  oscillated, ran out of time, collided), or it stopped (either stop token) within
  ``partial_m`` (2 m);
- ``miss``: neither.

SPL (success weighted by path length) is ``stop * L / max(L, path_length)`` with L the
episode's shortest collision-free path. A summary (:func:`summarize`) gives, per modality and
overall, the counts and rates (fractions) of each outcome, collisions and invalid outputs, and
the mean and standard deviation of time, path length, final displacement and nearest approach
over all episodes, as the paper's tables aggregate over all trials. :func:`summary_markdown`
writes the tables' layout: SR = stop / partial / miss, t, d, final displacement (nearest).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

OUTCOMES = ("stop", "partial", "miss")
SUCCESS_M = 1.0
PARTIAL_M = 2.0
MODALITY_NAMES = {4: "pose", 5: "ego+pose", 6: "ego"}


def classify(end_reason: str, final_dist_m: float, nearest_dist_m: float,
             success_m: float = SUCCESS_M, partial_m: float = PARTIAL_M) -> str:
    """``end_reason`` is how the episode ended: goal_reached, goal_unreachable (the two stop
    tokens), collision or timeout."""
    if end_reason == "goal_reached" and final_dist_m <= success_m:
        return "stop"
    stopped = end_reason in ("goal_reached", "goal_unreachable")
    if nearest_dist_m <= success_m or (stopped and final_dist_m <= partial_m):
        return "partial"
    return "miss"


def spl(outcome: str, shortest_path_m: float, path_length_m: float) -> float:
    if outcome != "stop":
        return 0.0
    return float(shortest_path_m / max(shortest_path_m, path_length_m, 1e-9))


def _mean_std(x: pd.Series) -> dict[str, float]:
    v = x.to_numpy(np.float64)
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0}


def _group(df: pd.DataFrame) -> dict[str, Any]:
    n = len(df)
    out: dict[str, Any] = {"n": n}
    for o in OUTCOMES:
        k = int((df["outcome"] == o).sum())
        out[o] = k
        out[f"{o}_rate"] = k / n
    out["collisions"] = int(df["collided"].sum())
    out["collision_rate"] = out["collisions"] / n
    queries = int(df["n_queries"].sum())
    out["queries"] = queries
    out["invalid_outputs"] = int(df["n_invalid"].sum())
    out["invalid_rate"] = out["invalid_outputs"] / queries if queries else 0.0
    out["episodes_with_invalid"] = int((df["n_invalid"] > 0).sum())
    out["spl"] = float(df["spl"].mean())
    for col in ("time_s", "path_length_m", "final_dist_m", "nearest_dist_m"):
        out[col] = _mean_std(df[col])
    return out


def summarize(df: pd.DataFrame) -> dict[str, Any]:
    """``{"overall": {...}, "modality": {"4": {...}, ...}}`` from an episodes table."""
    return {
        "overall": _group(df),
        "modality": {str(m): _group(df[df["modality"] == m])
                     for m in sorted(int(v) for v in df["modality"].unique())},
    }


def _cells(g: dict[str, Any]) -> list[str]:
    def ms(key: str, digits: int) -> str:
        return f"{g[key]['mean']:.{digits}f} ± {g[key]['std']:.{digits}f}"

    return [
        f"{g['stop']}/{g['partial']}/{g['miss']}",
        ms("time_s", 1), ms("path_length_m", 2),
        f"{g['final_dist_m']['mean']:.2f} ({g['nearest_dist_m']['mean']:.2f})",
        f"{g['spl']:.2f}", str(g["collisions"]), f"{g['invalid_outputs']}/{g['queries']}",
    ]


HEADER = ("| Modality | Policy | SR (stop/partial/miss) ↑ | t (s) | d (m) "
          "| Δ (m) final (nearest) ↓ | SPL ↑ | collisions | invalid outputs |")


def table_rows(summary: dict[str, Any], policy: str) -> list[str]:
    """One row per modality, then the overall row, for the policy named ``policy``."""
    rows = []
    for m, g in summary["modality"].items():
        rows.append(f"| {MODALITY_NAMES.get(int(m), m)} | {policy} | " + " | ".join(_cells(g))
                    + " |")
    rows.append(f"| all | {policy} | " + " | ".join(_cells(summary["overall"])) + " |")
    return rows


def summary_markdown(summary: dict[str, Any], policy: str, note: str = "") -> str:
    lines = [
        f"# Closed-loop results: {policy}",
        "",
        f"SR = stop / partial / miss over n = {summary['overall']['n']} episodes; t, d: mean ± "
        "std over all episodes; Δ: mean final displacement (mean nearest approach). stop: "
        f"`<goal_reached>` within {SUCCESS_M:g} m; partial: within {SUCCESS_M:g} m without "
        f"stopping there, or stopped within {PARTIAL_M:g} m.",
        "",
        HEADER,
        "|" + "---|" * 9,
        *table_rows(summary, policy),
    ]
    if note:
        lines += ["", note]
    return "\n".join(lines) + "\n"
