"""ADE/FDE and the rates against hand-computed values; parse failures are counted, not raised."""

from __future__ import annotations

import numpy as np
import pytest

from gemnav_model.errors import GemNavModelError
from gemnav_model.metrics import displacement_errors, evaluate_predictions, markdown_table

NAN16 = np.full(16, np.nan)


def straight(step_m: float = 0.5) -> np.ndarray:
    """x = 0.5, 1.0, ..., 4.0 straight ahead, y = 0: (16,) x1, y1, ..., x8, y8."""
    return np.stack([step_m * np.arange(1, 9), np.zeros(8)], axis=1).reshape(-1)


def test_displacement_errors_by_hand() -> None:
    true = straight()
    shifted = (true.reshape(8, 2) + np.array([3.0, 4.0])).reshape(-1)  # every point 5 m off
    last_off = true.copy()
    last_off[14] += 1.0  # only x8 is 1 m off
    ade, fde = displacement_errors(
        np.stack([shifted, last_off, true]), np.stack([true, true, true])
    )
    np.testing.assert_allclose(ade, [5.0, 1.0 / 8, 0.0])
    np.testing.assert_allclose(fde, [5.0, 1.0, 0.0])


def _rows() -> dict[str, np.ndarray]:
    """Nine rows with known answers (see the asserts)."""
    t = straight()
    shifted = (t.reshape(8, 2) + np.array([3.0, 4.0])).reshape(-1)
    last_off = t.copy()
    last_off[14] += 1.0
    return {
        # pose: 2 trajectories decoded, 1 invalid | ego+pose: trajectory -> stop, reached ok |
        # ego: reached -> trajectory, unreachable ok, unreachable -> invalid, trajectory ok
        "modality": np.array([4, 4, 4, 5, 5, 6, 6, 6, 6]),
        "target": np.array(
            [
                "trajectory",
                "trajectory",
                "trajectory",
                "trajectory",
                "goal_reached",
                "goal_reached",
                "goal_unreachable",
                "goal_unreachable",
                "trajectory",
            ]
        ),
        "true_m": np.stack([t, t, t, t, NAN16, t, t, t, t]),
        "pred_kind": np.array(
            [
                "trajectory",
                "trajectory",
                "invalid",
                "goal_reached",
                "goal_reached",
                "trajectory",
                "goal_unreachable",
                "invalid",
                "trajectory",
            ]
        ),
        "pred_m": np.stack([shifted, last_off, NAN16, NAN16, NAN16, t, NAN16, NAN16, t]),
    }


def test_group_metrics_by_hand() -> None:
    r = _rows()
    m = evaluate_predictions(r["modality"], r["target"], r["true_m"], r["pred_kind"], r["pred_m"])
    pose, ep, ego, comb = m["pose"], m["ego+pose"], m["ego"], m["combined"]
    # pose: ADE over the two decoded rows (5 and 1/8), the invalid row only lowers the decode rate
    assert pose["ade_m"] == pytest.approx((5 + 1 / 8) / 2)
    assert pose["fde_m"] == pytest.approx((5 + 1) / 2)
    assert (pose["n"], pose["n_ade"], pose["n_trajectory"]) == (3, 2, 3)
    assert pose["decode_rate"] == pytest.approx(2 / 3)
    assert pose["stop_accuracy"] is None and pose["stop_n"] == 0
    # ego+pose: no decoded trajectory -> no ADE; one spurious stop; the stop row answered right
    assert ep["ade_m"] is None and ep["fde_m"] is None
    assert ep["spurious_stops"] == 1 and ep["spurious_stop_rate"] == 1.0
    assert (ep["stop_correct"], ep["stop_n"], ep["stop_accuracy"]) == (1, 1, 1.0)
    assert ep["decode_rate"] == 1.0
    # ego: a missed stop, one unreachable right and one invalid, one perfect trajectory
    assert ego["ade_m"] == 0.0 and ego["n_ade"] == 1
    assert (ego["missed_stops"], ego["missed_stop_rate"], ego["stop_accuracy"]) == (1, 1.0, 0.0)
    assert (ego["unreachable_correct"], ego["unreachable_n"], ego["unreachable_accuracy"]) == (
        1,
        2,
        0.5,
    )
    assert ego["decode_rate"] == pytest.approx(3 / 4)
    # combined pools the rows (not the group means)
    assert comb["n"] == 9 and comb["n_ade"] == 3
    assert comb["ade_m"] == pytest.approx((5 + 1 / 8 + 0) / 3)
    assert comb["fde_m"] == pytest.approx((5 + 1 + 0) / 3)
    assert comb["decode_rate"] == pytest.approx(7 / 9)
    assert (comb["stop_correct"], comb["stop_n"]) == (1, 2)
    assert (comb["spurious_stops"], comb["n_trajectory"]) == (1, 5)


def test_all_invalid_is_reported_not_raised() -> None:
    r = _rows()
    kinds = np.full(9, "invalid")
    m = evaluate_predictions(
        r["modality"], r["target"], r["true_m"], kinds, np.full((9, 16), np.nan)
    )
    for g in m.values():
        assert g["decode_rate"] == 0.0 and g["ade_m"] is None and g["fde_m"] is None
    assert m["combined"]["stop_accuracy"] == 0.0


def test_bad_inputs_are_clear_errors() -> None:
    r = _rows()
    with pytest.raises(GemNavModelError, match="pred_m has shape"):
        evaluate_predictions(
            r["modality"], r["target"], r["true_m"], r["pred_kind"], r["pred_m"][:, :8]
        )
    with pytest.raises(GemNavModelError, match="pred_kind values"):
        kinds = r["pred_kind"].copy()
        kinds[0] = "maybe"
        evaluate_predictions(r["modality"], r["target"], r["true_m"], kinds, r["pred_m"])
    with pytest.raises(GemNavModelError, match="non-finite predicted"):
        evaluate_predictions(
            r["modality"],
            r["target"],
            r["true_m"],
            r["pred_kind"],
            np.where(np.isnan(r["pred_m"]), np.nan, np.nan),
        )


def test_markdown_table_layout() -> None:
    r = _rows()
    m = evaluate_predictions(r["modality"], r["target"], r["true_m"], r["pred_kind"], r["pred_m"])
    md = markdown_table({"In-distribution (scand)": {"continuous": m}})
    assert "| Split | Decode | Pose | Ego+Pose | Ego | Combined | Stop Accuracy |" in md
    assert "| In-distribution (scand) | continuous | 2.56 | n/a | 0.00 | 1.71 | 1/2 |" in md
    assert "| 77.8% | 1/1/0/0 of 2 | 1/0/0/1 of 2 | 1/5 (1+0) | 9 |" in md


def test_every_stop_and_negative_row_is_counted_once() -> None:
    """The partitions of the issue, recomputed row by row with a plain loop over random answers
    (every target x answer combination occurs): correct + missed + wrong + invalid == n."""
    rng = np.random.default_rng(11)
    n = 400
    kinds = ("trajectory", "goal_reached", "goal_unreachable", "invalid")
    target = rng.choice(kinds[:3], n)
    pred_kind = rng.choice(kinds, n)
    modality = rng.choice([4, 5, 6], n)
    true_m = np.where((target == "trajectory")[:, None], straight()[None, :], np.nan)
    pred_m = np.where((pred_kind == "trajectory")[:, None], straight(0.6)[None, :], np.nan)
    m = evaluate_predictions(modality, target, true_m, pred_kind, pred_m)
    for group, sel in (("combined", np.ones(n, bool)), ("ego", modality == 6)):
        by_hand: dict[str, int] = {}
        for t, k in zip(target[sel], pred_kind[sel], strict=True):
            by_hand[f"{t}->{k}"] = by_hand.get(f"{t}->{k}", 0) + 1
        g = m[group]
        assert (g["stop_correct"], g["missed_stops"], g["wrong_stops"], g["invalid_stops"]) == (
            by_hand.get("goal_reached->goal_reached", 0),
            by_hand.get("goal_reached->trajectory", 0),
            by_hand.get("goal_reached->goal_unreachable", 0),
            by_hand.get("goal_reached->invalid", 0),
        )
        parts = ("stop_correct", "missed_stops", "wrong_stops", "invalid_stops")
        assert sum(g[k] for k in parts) == g["stop_n"] == int((target[sel] == "goal_reached").sum())
        neg = ("unreachable_correct", "unreachable_missed", "unreachable_wrong")
        assert [g[k] for k in neg] == [
            by_hand.get(f"goal_unreachable->{k}", 0)
            for k in ("goal_unreachable", "trajectory", "goal_reached")
        ]
        assert sum(g[k] for k in (*neg, "unreachable_invalid")) == g["unreachable_n"]
        assert (g["spurious_goal_reached"], g["spurious_unreachable"]) == (
            by_hand.get("trajectory->goal_reached", 0),
            by_hand.get("trajectory->goal_unreachable", 0),
        )
        assert g["spurious_stops"] == g["spurious_goal_reached"] + g["spurious_unreachable"]
        assert g["missed_stop_rate"] == pytest.approx(g["missed_stops"] / g["stop_n"])
