"""Value-bin alphabet (paper Eq. 1-3) and the token mapping onto reserved ``<unusedN>`` tokens.

Each waypoint axis is quantised to one of ``K = 64`` uniform bins on ``[-B, B]``, ``B = 15`` m:

    b(v) = min(K - 1, floor((v + B) / (2B) * K))      clamped to [0, K-1] at both edges
    c(b) = -B + (b + 1/2) * 2B / K                    bin centre, metres

A bin spans 0.469 m, so the snap error is at most half a bin (0.234 m) inside [-B, B].

The 69 model tokens (64 value bins, then the five role tokens in the order of ``ROLE_NAMES``) are
the tokenizer's ``<unusedN>`` strings sorted by N, found at run time: which of them survive in a
given Gemma 4 tokenizer is not fixed, so no id is ever hard-coded. The mapping (strings and ids)
is saved with every adapter and checked against the tokenizer whenever an adapter is reused.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gemnav_data.framestore import read_json_object
from gemnav_data.manifest import N_WAYPOINTS, TARGET_REACHED, TARGET_TRAJECTORY, TARGET_UNREACHABLE
from gemnav_model.errors import GemNavModelError

N_BINS = 64
BOUND_M = 15.0
BIN_WIDTH_M = 2 * BOUND_M / N_BINS
HALF_BIN_M = BIN_WIDTH_M / 2
BIN_CENTRES_M = (-BOUND_M + (np.arange(N_BINS) + 0.5) * BIN_WIDTH_M).astype(np.float64)

ROLE_NAMES = ("bot_traj", "eot_traj", "goal_reached", "goal_coord", "goal_unreachable")
N_RESERVED = N_BINS + len(ROLE_NAMES)
N_VALUES = 2 * N_WAYPOINTS  # x1, y1, ..., x8, y8
TRAJECTORY_LEN = N_VALUES + 2  # <bot_traj> 16 values <eot_traj>
STOP_LEN = 3  # <bot_traj> <goal_reached|goal_unreachable> <eot_traj>
# Positions of the value tokens inside a trajectory target (after <bot_traj>).
VALUE_SLICE = slice(1, 1 + N_VALUES)

_UNUSED_RE = re.compile(r"<unused(\d+)>")
MAPPING_VERSION = 1


# --- the pure numpy core -------------------------------------------------------------------


def bin_index(values_m: np.ndarray | float) -> np.ndarray:
    """Bin index b(v) of Eq. 1 for any array of metres, clamped to [0, K-1]."""
    v = np.asarray(values_m, dtype=np.float64)
    if not np.all(np.isfinite(v)):
        raise GemNavModelError(
            f"bin_index: values must be finite metres, got {v[~np.isfinite(v)][:4]}"
        )
    b = np.floor((v + BOUND_M) / (2 * BOUND_M) * N_BINS)
    return np.clip(b, 0, N_BINS - 1).astype(np.int64)


def bin_centre(bins: np.ndarray | int) -> np.ndarray:
    """Centre c(b) of Eq. 1, metres."""
    b = np.asarray(bins, dtype=np.int64)
    if np.any((b < 0) | (b >= N_BINS)):
        raise GemNavModelError(f"bin_centre: bin indices must lie in [0, {N_BINS - 1}], got {b}")
    return BIN_CENTRES_M[b]


def snap(values_m: np.ndarray | float) -> np.ndarray:
    """Round trip through the alphabet: c(b(v))."""
    return BIN_CENTRES_M[bin_index(values_m)]


def decode_continuous(bin_logits: np.ndarray) -> np.ndarray:
    """Eq. 3: softmax over the last axis (K value-bin logits), expectation over bin centres."""
    z = np.asarray(bin_logits, dtype=np.float64)
    _check_last_axis(z.shape)
    z = z - z.max(axis=-1, keepdims=True)
    p = np.exp(z)
    p /= p.sum(axis=-1, keepdims=True)
    return p @ BIN_CENTRES_M


def decode_snapped(bin_logits: np.ndarray) -> np.ndarray:
    """Bin-snapped decoding: centre of the argmax bin."""
    z = np.asarray(bin_logits)
    _check_last_axis(z.shape)
    return BIN_CENTRES_M[np.argmax(z, axis=-1)]


def soft_decode_torch(bin_logits: torch.Tensor) -> torch.Tensor:
    """Eq. 3 in torch, differentiable (the auxiliary loss uses it); computed in float32."""
    _check_last_axis(tuple(bin_logits.shape))
    centres = torch.as_tensor(BIN_CENTRES_M, dtype=torch.float32, device=bin_logits.device)
    return torch.softmax(bin_logits.float(), dim=-1) @ centres


def _check_last_axis(shape: tuple[int, ...]) -> None:
    if not shape or shape[-1] != N_BINS:
        raise GemNavModelError(f"value-bin logits need a last axis of {N_BINS}, got shape {shape}")


# --- the token mapping ---------------------------------------------------------------------


@dataclass(frozen=True)
class DecodedTarget:
    """A generated or stored target sequence read back: its kind and (for trajectories) values."""

    kind: str  # trajectory | goal_reached | goal_unreachable | invalid
    waypoints_m: np.ndarray | None  # (16,) bin centres x1, y1, ..., x8, y8, or None


@dataclass(frozen=True)
class TokenMap:
    """The 64 value-bin tokens and 5 role tokens, by string and id."""

    bin_tokens: tuple[str, ...]
    bin_ids: tuple[int, ...]
    role_tokens: tuple[str, ...]  # in ROLE_NAMES order
    role_ids: tuple[int, ...]

    def __post_init__(self) -> None:
        problems = []
        if len(self.bin_tokens) != N_BINS or len(self.bin_ids) != N_BINS:
            problems.append(f"{N_BINS} value-bin tokens expected, got {len(self.bin_tokens)}")
        if len(self.role_tokens) != len(ROLE_NAMES) or len(self.role_ids) != len(ROLE_NAMES):
            problems.append(f"{len(ROLE_NAMES)} role tokens expected, got {len(self.role_tokens)}")
        ids = list(self.bin_ids) + list(self.role_ids)
        if len(set(ids)) != len(ids):
            problems.append("token ids are not distinct")
        if problems:
            raise GemNavModelError("invalid token mapping: " + "; ".join(problems))

    # ids of the roles, by name
    def role_id(self, name: str) -> int:
        return self.role_ids[ROLE_NAMES.index(name)]

    def role_token(self, name: str) -> str:
        return self.role_tokens[ROLE_NAMES.index(name)]

    @property
    def bot_id(self) -> int:
        return self.role_id("bot_traj")

    @property
    def eot_id(self) -> int:
        return self.role_id("eot_traj")

    @property
    def all_ids(self) -> tuple[int, ...]:
        return self.bin_ids + self.role_ids

    @property
    def all_tokens(self) -> tuple[str, ...]:
        return self.bin_tokens + self.role_tokens

    # --- construction ---
    @classmethod
    def from_tokenizer(cls, tokenizer: Any, source: str = "tokenizer") -> TokenMap:
        """Find the ``<unusedN>`` tokens in a tokenizer; a clear error if fewer than 69.

        Text containing these strings must tokenize to one id per token (the prompt writes the
        goal coordinate as text); a tokenizer that would split them gets them registered as
        unnormalised added tokens, which keeps their ids.
        """
        vocab: dict[str, int] = tokenizer.get_vocab()
        found = sorted(
            ((int(m.group(1)), tok) for tok in vocab if (m := _UNUSED_RE.fullmatch(tok))),
        )
        if len(found) < N_RESERVED:
            raise GemNavModelError(
                f"{source}: has {len(found)} reserved <unusedN> tokens, GemNav needs {N_RESERVED} "
                f"({N_BINS} value bins + {len(ROLE_NAMES)} role tokens); use a Gemma 4 tokenizer "
                "(or `gemnav-model make-tiny DIR` for tests)"
            )
        tokens = [tok for _, tok in found[:N_RESERVED]]
        _ensure_atomic(tokenizer, tokens, source)
        ids = [int(vocab[t]) for t in tokens]
        return cls(
            bin_tokens=tuple(tokens[:N_BINS]),
            bin_ids=tuple(ids[:N_BINS]),
            role_tokens=tuple(tokens[N_BINS:]),
            role_ids=tuple(ids[N_BINS:]),
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "version": MAPPING_VERSION,
            "n_bins": N_BINS,
            "bound_m": BOUND_M,
            "value_bins": [
                {"token": t, "id": i} for t, i in zip(self.bin_tokens, self.bin_ids, strict=True)
            ],
            "roles": {
                n: {"token": t, "id": i}
                for n, t, i in zip(ROLE_NAMES, self.role_tokens, self.role_ids, strict=True)
            },
        }

    @classmethod
    def from_json(cls, obj: dict[str, Any], source: str = "token mapping") -> TokenMap:
        try:
            if (
                obj["version"] != MAPPING_VERSION
                or obj["n_bins"] != N_BINS
                or obj["bound_m"] != BOUND_M
            ):
                raise GemNavModelError(
                    f"{source}: token mapping version {obj['version']} with K={obj['n_bins']}, "
                    f"B={obj['bound_m']} m; this toolkit uses version {MAPPING_VERSION}, "
                    f"K={N_BINS}, B={BOUND_M} m"
                )
            bins = obj["value_bins"]
            roles = [obj["roles"][n] for n in ROLE_NAMES]
            return cls(
                bin_tokens=tuple(str(b["token"]) for b in bins),
                bin_ids=tuple(int(b["id"]) for b in bins),
                role_tokens=tuple(str(r["token"]) for r in roles),
                role_ids=tuple(int(r["id"]) for r in roles),
            )
        except (KeyError, TypeError) as exc:
            raise GemNavModelError(f"{source}: malformed token mapping (missing {exc})") from exc

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> TokenMap:
        raw = read_json_object(path, "the run folder is damaged: retrain it or restore the file")
        return cls.from_json(raw, source=str(path))

    def check_same(self, other: TokenMap, what: str) -> None:
        """Refuse a mapping that differs from this one (an adapter trained on another tokenizer)."""
        if self == other:
            return
        diffs = [
            f"{a}->{i} vs {b}->{j}"
            for a, i, b, j in zip(
                self.all_tokens, self.all_ids, other.all_tokens, other.all_ids, strict=True
            )
            if (a, i) != (b, j)
        ]
        raise GemNavModelError(
            f"{what}: token mapping differs from the model's tokenizer in {len(diffs)} of "
            f"{N_RESERVED} tokens (first: {diffs[0]}); use the base model the adapter was "
            "trained on"
        )

    # --- targets ---
    def trajectory_ids(self, waypoints_m: np.ndarray) -> np.ndarray:
        """Eq. 2: ``(..., 16)`` waypoints -> ``(..., 18)`` ids <bot_traj> v... <eot_traj>."""
        w = np.asarray(waypoints_m, dtype=np.float64)
        if w.shape[-1:] != (N_VALUES,):
            raise GemNavModelError(f"waypoints need a last axis of {N_VALUES}, got shape {w.shape}")
        values = np.asarray(self.bin_ids, dtype=np.int64)[bin_index(w)]
        lead = w.shape[:-1]
        bot = np.full((*lead, 1), self.bot_id, dtype=np.int64)
        eot = np.full((*lead, 1), self.eot_id, dtype=np.int64)
        return np.concatenate([bot, values, eot], axis=-1)

    def stop_ids(self, target: str) -> np.ndarray:
        if target not in (TARGET_REACHED, TARGET_UNREACHABLE):
            raise GemNavModelError(
                f"stop target must be {TARGET_REACHED} or {TARGET_UNREACHABLE}, got {target!r}"
            )
        return np.array([self.bot_id, self.role_id(target), self.eot_id], dtype=np.int64)

    def target_ids(self, target: str, waypoints_m: np.ndarray | None) -> np.ndarray:
        """The target sequence of one manifest row: 18 ids for a trajectory, 3 for a stop."""
        if target == TARGET_TRAJECTORY:
            if waypoints_m is None:
                raise GemNavModelError("a trajectory row needs 16 waypoint values, got null")
            return self.trajectory_ids(waypoints_m)
        return self.stop_ids(target)

    def goal_coord_text(self, goal_xy_m: np.ndarray) -> str:
        """``<goal_coord><x><y>`` as token strings, for the prompt."""
        bx, by = bin_index(np.asarray(goal_xy_m, dtype=np.float64).reshape(2))
        return self.role_token("goal_coord") + self.bin_tokens[int(bx)] + self.bin_tokens[int(by)]

    def goal_coord_ids(self, goal_xy_m: np.ndarray) -> list[int]:
        bx, by = bin_index(np.asarray(goal_xy_m, dtype=np.float64).reshape(2))
        return [self.role_id("goal_coord"), self.bin_ids[int(bx)], self.bin_ids[int(by)]]

    def bin_of_id(self) -> dict[int, int]:
        return {i: b for b, i in enumerate(self.bin_ids)}

    def decode_ids(self, ids: list[int] | np.ndarray) -> DecodedTarget:
        """Read a generated sequence back (bin-snapped); anything malformed is ``invalid``."""
        seq = [int(i) for i in ids]
        if self.bot_id in seq:
            seq = seq[seq.index(self.bot_id) + 1 :]
        if self.eot_id in seq:
            seq = seq[: seq.index(self.eot_id)]
        for stop in (TARGET_REACHED, TARGET_UNREACHABLE):
            if seq == [self.role_id(stop)]:
                return DecodedTarget(stop, None)
        lookup = self.bin_of_id()
        if len(seq) == N_VALUES and all(i in lookup for i in seq):
            return DecodedTarget(TARGET_TRAJECTORY, BIN_CENTRES_M[[lookup[i] for i in seq]])
        return DecodedTarget("invalid", None)


def _ensure_atomic(tokenizer: Any, tokens: list[str], source: str) -> None:
    split = [t for t in tokens if len(tokenizer.encode(t, add_special_tokens=False)) != 1]
    if split:
        from tokenizers import AddedToken

        tokenizer.add_tokens([AddedToken(t, special=False, normalized=False) for t in split])
        still = [t for t in split if len(tokenizer.encode(t, add_special_tokens=False)) != 1]
        if still:
            raise GemNavModelError(
                f"{source}: reserved tokens such as {still[0]} do not tokenize to a single id; "
                "the tokenizer is not usable for GemNav prompts"
            )


# A bin row closer to another than this fraction of the median row norm is "near-identical".
SEPARATION_WARN = 0.01


def bin_separation(rows: Any) -> dict[str, Any]:
    """How far apart the 64 value-bin token embeddings are (``(64, d)`` rows, any array).

    The reserved ``<unusedN>`` rows are never trained (LoRA leaves embeddings frozen): if the
    base model's rows are near-identical, the bins cannot be told apart in the input and the
    tied output head. Returns the minimum and median pairwise Euclidean distance, the median
    row norm, the largest cosine similarity, the closest pair and ``distinct`` (min distance
    >= ``SEPARATION_WARN`` x median norm).
    """
    e = np.asarray(rows, np.float64)
    norms = np.linalg.norm(e, axis=1)
    sq = np.sum(e * e, axis=1)
    dist = np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2 * e @ e.T, 0.0))
    unit = e / np.maximum(norms, 1e-30)[:, None]
    cos = unit @ unit.T
    iu = np.triu_indices(len(e), k=1)
    k = int(np.argmin(dist[iu]))
    median_norm = float(np.median(norms))
    min_dist = float(dist[iu][k])
    return {
        "min_pairwise_distance": min_dist,
        "median_pairwise_distance": float(np.median(dist[iu])),
        "median_norm": median_norm,
        "max_cosine": float(np.max(cos[iu])),
        "closest_bins": [int(iu[0][k]), int(iu[1][k])],
        "distinct": bool(median_norm > 0 and min_dist >= SEPARATION_WARN * median_norm),
    }


def separation_message(s: dict[str, Any]) -> str:
    figures = (
        f"min pairwise distance {s['min_pairwise_distance']:.4g} (bins {s['closest_bins'][0]} "
        f"and {s['closest_bins'][1]}), median {s['median_pairwise_distance']:.4g}, median row "
        f"norm {s['median_norm']:.4g}, max cosine {s['max_cosine']:.4f}"
    )
    if s["distinct"]:
        return f"gemnav-train: value-bin token embeddings are distinguishable: {figures}"
    return (
        f"gemnav-train: WARNING: value-bin token embeddings are near-identical: {figures}; the "
        f"64 <unusedN> rows are never trained, so the bins may not be told apart. Check that "
        "--model is the intended base model and its tokenizer's <unusedN> mapping"
    )
