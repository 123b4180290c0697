"""Cross-entropy on the target plus the soft-decoded auxiliary loss (Eqs. 3-4)."""
# Fixtures are imported from model_fixtures and rebound as test arguments:
# ruff: noqa: F401, F811

from __future__ import annotations

import numpy as np
import pytest
import torch
from model_fixtures import tiny_dir, tiny_processor, token_map
from torch.nn import functional

from gemnav_model.loss import aux_loss, ce_loss, total_loss
from gemnav_model.tokens import BIN_CENTRES_M, TokenMap

V = 512
PROMPT = 30


def _row(token_map: TokenMap, target: str, wp: np.ndarray) -> torch.Tensor:
    ids = token_map.target_ids(target, wp if target == "trajectory" else None)
    labels = torch.full((PROMPT + 18,), -100, dtype=torch.long)
    labels[-len(ids) :] = torch.as_tensor(ids)
    return labels


def _setup(
    token_map: TokenMap, seed: int = 0, grad: bool = False
) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    rng = np.random.default_rng(seed)
    wp = rng.uniform(-5, 5, 16)
    labels = _row(token_map, "trajectory", wp)[None]
    logits = torch.tensor(rng.normal(size=(1, 19, V)), dtype=torch.float32, requires_grad=grad)
    return logits, labels, wp


def test_aux_gradient_only_through_value_bin_logits(token_map: TokenMap) -> None:
    logits, labels, wp = _setup(token_map, grad=True)
    aux = aux_loss(
        logits, labels, torch.tensor([True]), torch.tensor(wp[None], dtype=torch.float32), token_map
    )
    aux.backward()
    assert logits.grad is not None
    g = logits.grad[0]
    bins = list(token_map.bin_ids)
    other = [c for c in range(V) if c not in set(bins)]
    value_pos = list(range(1, 17))  # kept logit j predicts target token j: 1..16 are the values
    other_pos = [0, 17, 18]  # predicting <bot_traj>, <eot_traj>, and nothing
    assert torch.count_nonzero(g[:, other]) == 0
    assert torch.count_nonzero(g[other_pos]) == 0
    assert torch.all(g[value_pos][:, bins].abs().sum(dim=1) > 0)


def test_aux_value_is_eq4(token_map: TokenMap) -> None:
    logits, labels, wp = _setup(token_map, seed=1)
    aux = aux_loss(
        logits, labels, torch.tensor([True]), torch.tensor(wp[None], dtype=torch.float32), token_map
    )
    z = logits.detach().numpy()[0, 1:17][:, list(token_map.bin_ids)].astype(np.float64)
    p = np.exp(z - z.max(axis=1, keepdims=True))
    p /= p.sum(axis=1, keepdims=True)
    a_hat = p @ BIN_CENTRES_M
    assert float(aux) == pytest.approx(np.sum((a_hat - wp) ** 2) / 16, rel=1e-5)


def test_stop_rows_have_no_aux_and_mixed_batches(token_map: TokenMap) -> None:
    logits, labels, wp = _setup(token_map, seed=2)
    stop = _row(token_map, "goal_reached", wp)[None]
    zero = aux_loss(logits, stop, torch.tensor([False]), torch.zeros(1, 16), token_map)
    assert float(zero) == 0.0
    both_labels = torch.cat([labels, stop])
    both_logits = torch.cat([logits, logits.flip(0)]).detach()
    wps = torch.tensor(np.stack([wp, np.zeros(16)]), dtype=torch.float32)
    mixed = aux_loss(both_logits, both_labels, torch.tensor([True, False]), wps, token_map)
    single = aux_loss(logits.detach(), labels, torch.tensor([True]), wps[:1], token_map)
    assert float(mixed) == pytest.approx(float(single))


def test_ce_covers_exactly_the_target_and_total(token_map: TokenMap) -> None:
    logits, labels, wp = _setup(token_map, seed=3)
    ce = ce_loss(logits, labels)
    ids = labels[0, -18:]
    assert float(ce) == pytest.approx(
        float(functional.cross_entropy(logits[0, :18], ids)), rel=1e-6
    )
    stop = _row(token_map, "goal_unreachable", wp)[None]
    ce_stop = ce_loss(logits, stop)
    assert float(ce_stop) == pytest.approx(
        float(functional.cross_entropy(logits[0, 15:18], stop[0, -3:])), rel=1e-6
    )
    parts = total_loss(
        logits,
        labels,
        torch.tensor([True]),
        torch.tensor(wp[None], dtype=torch.float32),
        token_map,
        lambda_aux=0.1,
    )
    assert float(parts.loss) == pytest.approx(float(parts.ce) + 0.1 * float(parts.aux), rel=1e-6)
    no_aux = total_loss(
        logits,
        labels,
        torch.tensor([True]),
        torch.tensor(wp[None], dtype=torch.float32),
        token_map,
        lambda_aux=0.0,
    )
    assert float(no_aux.loss) == pytest.approx(float(no_aux.ce)) and float(no_aux.aux) > 0


def test_too_few_kept_logits_is_an_error(token_map: TokenMap) -> None:
    logits, labels, _ = _setup(token_map)
    with pytest.raises(Exception, match="keep"):
        ce_loss(logits[:, -10:], labels)
