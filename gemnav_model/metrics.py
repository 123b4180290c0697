"""Offline validation metrics of the paper's Table 1 (and its appendix "Validation Setup Detail").

Pure numpy over one array per field, one entry per evaluated manifest row:

- ``modality`` (n,) 4 pose, 5 ego+pose, 6 ego; ``target`` (n,) the manifest target;
  ``true_m`` (n, 16) x1, y1, ..., x8, y8 (NaN where a stop row has none);
- ``pred_kind`` (n,) what the model emitted: ``trajectory``, ``goal_reached``,
  ``goal_unreachable`` or ``invalid`` (a parse failure: counted, never raised);
  ``pred_m`` (n, 16), NaN unless ``pred_kind`` is ``trajectory``.

Per group (each modality and ``combined``, all rows pooled):

- ``ade_m`` / ``fde_m``: mean over trajectory rows whose output decoded to a trajectory of the
  mean (ADE) or last-waypoint (FDE) Euclidean error, metres; ``None`` when no such row exists.
  ``n_ade`` says how many rows it averages (rows that failed to decode are in the decode rate,
  not the ADE).
- ``decode_rate``: fraction of all rows whose output is a valid trajectory or stop sequence.
- Stop rows (target ``goal_reached``) fall in exactly one of four counts, so
  ``stop_correct + missed_stops + wrong_stops + invalid_stops == stop_n``: answered
  ``goal_reached`` (correct; ``stop_accuracy`` = ``stop_correct``/``stop_n``, the paper's
  "50/50"), answered with a trajectory (missed), answered the other stop token
  ``goal_unreachable`` (wrong), unparseable output (invalid). Each has its rate over ``stop_n``.
- Negatives (target ``goal_unreachable``) likewise: ``unreachable_correct + unreachable_missed
  + unreachable_wrong + unreachable_invalid == unreachable_n`` (missed: a trajectory; wrong:
  ``goal_reached``); ``unreachable_accuracy`` = correct / n.
- Trajectory rows answered with a stop token: ``spurious_stops`` = ``spurious_goal_reached`` +
  ``spurious_unreachable`` (either kind: the robot would halt), rates over ``n_trajectory``;
  ``invalid_trajectories`` counts the trajectory rows with unparseable output.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gemnav_data.manifest import (
    MODALITIES,
    MODALITY_NAMES,
    N_WAYPOINTS,
    TARGET_REACHED,
    TARGET_TRAJECTORY,
    TARGET_UNREACHABLE,
)
from gemnav_model.errors import GemNavModelError

INVALID = "invalid"
PRED_KINDS = (TARGET_TRAJECTORY, TARGET_REACHED, TARGET_UNREACHABLE, INVALID)
COMBINED = "combined"
GROUPS = (*(MODALITY_NAMES[m] for m in MODALITIES), COMBINED)  # pose, ego+pose, ego, combined
STOP_KINDS = (TARGET_REACHED, TARGET_UNREACHABLE)
# The partitions every metrics block satisfies (tests recompute them from the raw arrays).
STOP_PARTS = ("stop_correct", "missed_stops", "wrong_stops", "invalid_stops")
NEGATIVE_PARTS = (
    "unreachable_correct",
    "unreachable_missed",
    "unreachable_wrong",
    "unreachable_invalid",
)


def displacement_errors(pred_m: np.ndarray, true_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-row ADE and FDE (metres) of ``(n, 16)`` predictions against ``(n, 16)`` truth."""
    p = np.asarray(pred_m, np.float64).reshape(-1, N_WAYPOINTS, 2)
    t = np.asarray(true_m, np.float64).reshape(-1, N_WAYPOINTS, 2)
    dist = np.linalg.norm(p - t, axis=-1)  # (n, 8)
    return dist.mean(axis=1), dist[:, -1]


def _rate(k: int, n: int) -> float | None:
    return None if n == 0 else k / n


def _mean(x: np.ndarray) -> float | None:
    return None if x.size == 0 else float(x.mean())


def group_metrics(
    target: np.ndarray, true_m: np.ndarray, pred_kind: np.ndarray, pred_m: np.ndarray
) -> dict[str, Any]:
    """The metrics of one group of rows (see the module docstring)."""
    is_traj = target == TARGET_TRAJECTORY
    decoded_traj = is_traj & (pred_kind == TARGET_TRAJECTORY)
    ade, fde = displacement_errors(pred_m[decoded_traj], true_m[decoded_traj])
    valid = pred_kind != INVALID
    reached = target == TARGET_REACHED
    unreach = target == TARGET_UNREACHABLE
    def count(rows: np.ndarray, kind: str) -> int:
        return int((rows & (pred_kind == kind)).sum())

    stop_n, unreach_n, traj_n = int(reached.sum()), int(unreach.sum()), int(is_traj.sum())
    stops = {
        "stop_correct": count(reached, TARGET_REACHED),
        "missed_stops": count(reached, TARGET_TRAJECTORY),
        "wrong_stops": count(reached, TARGET_UNREACHABLE),
        "invalid_stops": count(reached, INVALID),
    }
    negatives = {
        "unreachable_correct": count(unreach, TARGET_UNREACHABLE),
        "unreachable_missed": count(unreach, TARGET_TRAJECTORY),
        "unreachable_wrong": count(unreach, TARGET_REACHED),
        "unreachable_invalid": count(unreach, INVALID),
    }
    spurious = {
        "spurious_goal_reached": count(is_traj, TARGET_REACHED),
        "spurious_unreachable": count(is_traj, TARGET_UNREACHABLE),
    }
    n_spurious = sum(spurious.values())
    n = int(target.size)
    return {
        "n": n,
        "ade_m": _mean(ade),
        "fde_m": _mean(fde),
        "n_ade": int(decoded_traj.sum()),
        "n_trajectory": int(is_traj.sum()),
        "decode_rate": _rate(int(valid.sum()), n),
        "n_decoded": int(valid.sum()),
        "stop_accuracy": _rate(stops["stop_correct"], stop_n),
        "stop_n": stop_n,
        **stops,
        "missed_stop_rate": _rate(stops["missed_stops"], stop_n),
        "wrong_stop_rate": _rate(stops["wrong_stops"], stop_n),
        "invalid_stop_rate": _rate(stops["invalid_stops"], stop_n),
        "spurious_stop_rate": _rate(n_spurious, traj_n),
        "spurious_stops": n_spurious,
        **spurious,
        "spurious_goal_reached_rate": _rate(spurious["spurious_goal_reached"], traj_n),
        "spurious_unreachable_rate": _rate(spurious["spurious_unreachable"], traj_n),
        "invalid_trajectories": count(is_traj, INVALID),
        "unreachable_accuracy": _rate(negatives["unreachable_correct"], unreach_n),
        "unreachable_n": unreach_n,
        **negatives,
    }


def evaluate_predictions(
    modality: np.ndarray,
    target: np.ndarray,
    true_m: np.ndarray,
    pred_kind: np.ndarray,
    pred_m: np.ndarray,
) -> dict[str, dict[str, Any]]:
    """Metrics for each of ``pose``, ``ego+pose``, ``ego`` and ``combined``."""
    modality = np.asarray(modality, np.int64)
    target = np.asarray(target, dtype=object)
    pred_kind = np.asarray(pred_kind, dtype=object)
    true_m = np.asarray(true_m, np.float64)
    pred_m = np.asarray(pred_m, np.float64)
    _check(modality, target, true_m, pred_kind, pred_m)
    out = {}
    for m in MODALITIES:
        sel = modality == m
        out[MODALITY_NAMES[m]] = group_metrics(
            target[sel], true_m[sel], pred_kind[sel], pred_m[sel]
        )
    out[COMBINED] = group_metrics(target, true_m, pred_kind, pred_m)
    return out


def _check(
    modality: np.ndarray,
    target: np.ndarray,
    true_m: np.ndarray,
    pred_kind: np.ndarray,
    pred_m: np.ndarray,
) -> None:
    n = modality.shape[0]
    problems = []
    for name, arr in (("target", target), ("pred_kind", pred_kind)):
        if arr.shape != (n,):
            problems.append(f"{name} has shape {arr.shape}, expected ({n},)")
    for name, arr in (("true_m", true_m), ("pred_m", pred_m)):
        if arr.shape != (n, 2 * N_WAYPOINTS):
            problems.append(f"{name} has shape {arr.shape}, expected ({n}, {2 * N_WAYPOINTS})")
    if not problems:
        bad_kind = sorted(set(pred_kind.tolist()) - set(PRED_KINDS))
        if bad_kind:
            problems.append(f"pred_kind values {bad_kind} (valid: {PRED_KINDS})")
        traj_rows = target == TARGET_TRAJECTORY
        if not np.isfinite(true_m[traj_rows]).all():
            problems.append("trajectory rows with non-finite true waypoints")
        pred_rows = pred_kind == TARGET_TRAJECTORY
        if not np.isfinite(pred_m[pred_rows]).all():
            problems.append("rows decoded as trajectories with non-finite predicted waypoints")
    if problems:
        raise GemNavModelError("evaluate_predictions: " + "; ".join(problems))


# --- the markdown table ----------------------------------------------------------------------


def _fmt(x: float | None, digits: int = 2) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f}%"


def markdown_table(results: dict[str, dict[str, dict[str, dict[str, Any]]]]) -> str:
    """``results[set_label][decode_mode][group]`` -> the paper's Table 1 layout (ADE, m) plus a
    second table with FDE and the rates."""
    head = "| Split | Decode | Pose | Ego+Pose | Ego | Combined | Stop Accuracy |"
    lines = [
        "ADE (m) per goal modality; stop accuracy on the `goal_reached` rows.",
        "",
        head,
        "|---|---|---|---|---|---|---|",
    ]
    for label, modes in results.items():
        for mode, g in modes.items():
            c = g[COMBINED]
            stop = f"{c['stop_correct']}/{c['stop_n']}"
            lines.append(
                f"| {label} | {mode} | "
                + " | ".join(_fmt(g[k]["ade_m"]) for k in GROUPS)
                + f" | {stop} |"
            )
    lines += [
        "",
        "FDE (m) per goal modality and the output rates (all modalities pooled). Stop rows: "
        "correct + missed (a trajectory) + wrong (`<goal_unreachable>`) + invalid = all; "
        "negatives (`goal_unreachable` rows) likewise; spurious stops on trajectory rows by "
        "token (reached / unreachable).",
        "",
        "| Split | Decode | FDE Pose | FDE Ego+Pose | FDE Ego | FDE Combined | Decode rate | "
        "Stops correct/missed/wrong/invalid | Negatives correct/missed/wrong/invalid | "
        "Spurious stops (reached+unreachable) | Rows |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, modes in results.items():
        for mode, g in modes.items():
            c = g[COMBINED]
            stops = "/".join(str(c[k]) for k in STOP_PARTS) + f" of {c['stop_n']}"
            negs = "/".join(str(c[k]) for k in NEGATIVE_PARTS) + f" of {c['unreachable_n']}"
            spur = (
                f"{c['spurious_stops']}/{c['n_trajectory']} ({c['spurious_goal_reached']}+"
                f"{c['spurious_unreachable']})"
            )
            lines.append(
                f"| {label} | {mode} | "
                + " | ".join(_fmt(g[k]["fde_m"]) for k in GROUPS)
                + f" | {_pct(c['decode_rate'])} | {stops} | {negs} | {spur} | {c['n']} |"
            )
    return "\n".join(lines) + "\n"
