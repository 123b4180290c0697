"""Training loss: token cross-entropy on the target + lambda_aux * L_aux (paper Eqs. 3-4).

The logits passed in cover only the last ``K`` positions of the sequence (the model runs with
``logits_to_keep = K``, which spares the full-vocabulary logits of the ~300-1300 prompt
positions); position ``j`` of them predicts token ``L - K + j + 1``. The auxiliary term decodes
each of the 16 value positions of a trajectory row through the 64 value-bin logits only
(softmax, expectation over bin centres) and takes the mean squared error against the true
continuous waypoint values: 1/(2N) sum_k sum_a (a_hat - a)^2 per row, averaged over the rows.
Stop rows contribute to the cross-entropy only.

Loss weighting of the cross-entropy (``loss_weighting``):

- ``token`` (the paper's token-mean CE, default): the mean over the supervised tokens of the
  batch. With batch 1 that is one row's mean, so each row weighs the same and a 3-token stop
  row's tokens weigh 18/3 = 6x an 18-token trajectory row's.
- ``row``: each row's CE is the sum of its token losses divided by the trajectory target length
  (18), i.e. rows weigh by their length and every supervised token weighs the same whatever row
  it is in: a stop row then counts 3/18 of a trajectory row.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional

from gemnav_model.dataset import model_inputs
from gemnav_model.errors import GemNavModelError
from gemnav_model.prompt import IGNORE_INDEX
from gemnav_model.tokens import N_VALUES, TRAJECTORY_LEN, TokenMap, soft_decode_torch

LAMBDA_AUX = 0.1
LOSS_WEIGHTINGS = ("token", "row")


@dataclass(frozen=True)
class LossParts:
    loss: torch.Tensor
    ce: torch.Tensor
    aux: torch.Tensor


def shifted_targets(labels: torch.Tensor, n_logits: int) -> torch.Tensor:
    """Labels the kept logits predict: ``(B, K-1)`` (the last logit predicts nothing)."""
    if n_logits < 2 or n_logits > labels.shape[1]:
        raise GemNavModelError(f"need 2..{labels.shape[1]} kept logits, got {n_logits}")
    return labels[:, labels.shape[1] - n_logits + 1 :]


def value_positions(
    targets: torch.Tensor, is_trajectory: torch.Tensor, token_map: TokenMap
) -> torch.Tensor:
    """Mask ``(B, K-1)`` of the positions whose target is a value-bin token on trajectory rows."""
    bins = torch.as_tensor(token_map.bin_ids, device=targets.device)
    return torch.isin(targets, bins) & is_trajectory.to(targets.device)[:, None]


def aux_loss(
    logits: torch.Tensor,
    labels: torch.Tensor,
    is_trajectory: torch.Tensor,
    waypoints_m: torch.Tensor,
    token_map: TokenMap,
) -> torch.Tensor:
    """Eq. 4 from the kept logits ``(B, K, V)``; zero (no gradient) when no row is a trajectory."""
    targets = shifted_targets(labels, logits.shape[1])
    mask = value_positions(targets, is_trajectory, token_map)
    n_rows = int(is_trajectory.sum())
    if n_rows == 0:
        return logits.new_zeros((), dtype=torch.float32)
    if int(mask.sum()) != n_rows * N_VALUES:
        raise GemNavModelError(
            f"{n_rows} trajectory rows but {int(mask.sum())} value positions in the kept logits; "
            f"expected {N_VALUES} per row (keep at least target length + 1 logits)"
        )
    bin_ids = torch.as_tensor(token_map.bin_ids, device=logits.device)
    # Boolean indexing walks rows in order, so row r's 16 predictions are x1, y1, ..., y8.
    bin_logits = logits[:, :-1][mask][:, bin_ids]  # (n_rows * 16, 64)
    predicted = soft_decode_torch(bin_logits)
    truth = waypoints_m.to(logits.device, torch.float32)[is_trajectory.to(logits.device)].reshape(
        -1
    )
    return functional.mse_loss(predicted, truth)


def ce_loss(logits: torch.Tensor, labels: torch.Tensor, weighting: str = "token") -> torch.Tensor:
    """Token cross-entropy over the supervised positions of the kept logits, weighted as the
    module docstring says (``token``: their mean; ``row``: per row sum / 18, mean over rows)."""
    if weighting not in LOSS_WEIGHTINGS:
        raise GemNavModelError(f"loss weighting {weighting!r}: use one of {LOSS_WEIGHTINGS}")
    targets = shifted_targets(labels, logits.shape[1])
    n_sup = int((targets != IGNORE_INDEX).sum())
    if n_sup != int((labels != IGNORE_INDEX).sum()):
        raise GemNavModelError(
            "kept logits do not cover every supervised position; keep more logits"
        )
    flat_logits = logits[:, :-1].float().reshape(-1, logits.shape[-1])
    if weighting == "token":
        return functional.cross_entropy(flat_logits, targets.reshape(-1), ignore_index=IGNORE_INDEX)
    per_token = functional.cross_entropy(
        flat_logits, targets.reshape(-1), ignore_index=IGNORE_INDEX, reduction="none"
    ).reshape(targets.shape)
    return (per_token.sum(dim=1) / TRAJECTORY_LEN).mean()


def total_loss(
    logits: torch.Tensor,
    labels: torch.Tensor,
    is_trajectory: torch.Tensor,
    waypoints_m: torch.Tensor,
    token_map: TokenMap,
    lambda_aux: float = LAMBDA_AUX,
    weighting: str = "token",
) -> LossParts:
    ce = ce_loss(logits, labels, weighting)
    # Computed (and logged) even at lambda_aux = 0, so the no-aux ablation reports it too.
    aux = aux_loss(logits, labels, is_trajectory, waypoints_m, token_map)
    return LossParts(loss=ce + lambda_aux * aux, ce=ce, aux=aux)


def batch_loss(
    model: torch.nn.Module,
    batch: dict[str, torch.Tensor],
    device: torch.device,
    dtype: torch.dtype,
    token_map: TokenMap,
    lambda_aux: float = LAMBDA_AUX,
    weighting: str = "token",
) -> LossParts:
    """The forward pass and loss of one collated batch, logits kept only over the target span
    (training, validation loss and the GPU bench all score a batch this way)."""
    n_target = int((batch["labels"] != IGNORE_INDEX).sum())
    out = model(**model_inputs(batch, device, dtype), logits_to_keep=n_target + 1)
    return total_loss(
        out.logits,
        batch["labels"].to(device),
        batch["is_trajectory"].to(device),
        batch["waypoints"].to(device),
        token_map,
        lambda_aux,
        weighting,
    )
