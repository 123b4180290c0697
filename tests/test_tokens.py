"""Value bins (Eq. 1-3) and the token mapping on the tiny tokenizer."""
# Fixtures are imported from model_fixtures and rebound as test arguments:
# ruff: noqa: F401, F811

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from model_fixtures import tiny_dir, tiny_processor, token_map

from gemnav_model.errors import GemNavModelError
from gemnav_model.tiny import tiny_tokenizer
from gemnav_model.tokens import (
    BIN_CENTRES_M,
    N_BINS,
    TokenMap,
    bin_centre,
    bin_index,
    decode_continuous,
    decode_snapped,
    snap,
    soft_decode_torch,
)


def test_alphabet_constants_match_the_paper() -> None:
    width = BIN_CENTRES_M[1] - BIN_CENTRES_M[0]
    assert width == pytest.approx(30 / 64)
    assert round(width, 3) == 0.469 and round(width / 2, 3) == 0.234
    assert BIN_CENTRES_M[0] == pytest.approx(-15 + 15 / 64)
    assert BIN_CENTRES_M[-1] == pytest.approx(15 - 15 / 64)


@settings(max_examples=300, deadline=None)
@given(st.floats(min_value=-15.0, max_value=15.0, allow_nan=False))
def test_round_trip_within_half_a_bin(v: float) -> None:
    assert abs(float(snap(v)) - v) <= 15 / 64 + 1e-12


@settings(max_examples=100, deadline=None)
@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False))
def test_clamped_at_the_edges(v: float) -> None:
    b = int(bin_index(v))
    assert 0 <= b < N_BINS
    if v >= 15:
        assert b == N_BINS - 1
    if v < -15:
        assert b == 0


def test_bin_index_formula_and_edges() -> None:
    assert bin_index(np.array([-15.0, -14.6, 0.0, -1e-9, 14.99, 15.0])).tolist() == [
        0,
        0,
        32,
        31,
        63,
        63,
    ]
    assert bin_centre(np.arange(N_BINS)).tolist() == BIN_CENTRES_M.tolist()
    with pytest.raises(GemNavModelError, match="finite"):
        bin_index(np.array([np.nan]))


def test_continuous_and_snapped_decode() -> None:
    logits = np.full((2, N_BINS), -1e4)
    logits[0, 10] = 0.0  # one-hot: both decoders give the centre
    logits[1, [20, 21]] = 0.0  # two equal bins: continuous lands between them
    assert decode_snapped(logits)[0] == BIN_CENTRES_M[10]
    assert decode_continuous(logits)[0] == pytest.approx(BIN_CENTRES_M[10])
    assert decode_continuous(logits)[1] == pytest.approx(
        (BIN_CENTRES_M[20] + BIN_CENTRES_M[21]) / 2
    )
    rng = np.random.default_rng(0)
    z = rng.normal(size=(5, N_BINS))
    assert np.allclose(soft_decode_torch(torch.tensor(z)).numpy(), decode_continuous(z), atol=1e-5)


def test_token_map_from_tiny_tokenizer(token_map: TokenMap, tiny_processor) -> None:
    tok = tiny_processor.tokenizer
    # The first 69 <unusedN> strings, sorted by N: bins <unused0..63>, roles <unused64..68>.
    assert token_map.bin_tokens == tuple(f"<unused{i}>" for i in range(64))
    assert token_map.role_tokens == tuple(f"<unused{i}>" for i in range(64, 69))
    assert list(token_map.all_ids) == tok.convert_tokens_to_ids(list(token_map.all_tokens))
    for t in token_map.all_tokens:
        assert len(tok.encode(t, add_special_tokens=False)) == 1


def test_numeric_sort_not_lexical() -> None:
    tok = tiny_tokenizer(n_unused=99)
    tm = TokenMap.from_tokenizer(tok)
    assert "<unused9>" in tm.bin_tokens and "<unused10>" in tm.bin_tokens  # lexical would skip 9


def test_too_few_reserved_tokens_is_a_clear_error() -> None:
    with pytest.raises(
        GemNavModelError, match=r"has 40 reserved <unusedN> tokens, GemNav needs 69"
    ):
        TokenMap.from_tokenizer(tiny_tokenizer(n_unused=40), source="tok")


def test_targets_are_18_and_3_tokens(token_map: TokenMap) -> None:
    wp = np.array([0.5, -0.2] * 8)
    ids = token_map.target_ids("trajectory", wp)
    assert ids.shape == (18,)
    assert ids[0] == token_map.bot_id and ids[-1] == token_map.eot_id
    assert ids[1:17].tolist() == [token_map.bin_ids[b] for b in bin_index(wp)]
    reached = token_map.target_ids("goal_reached", None)
    assert reached.tolist() == [
        token_map.bot_id,
        token_map.role_id("goal_reached"),
        token_map.eot_id,
    ]
    assert token_map.target_ids("goal_unreachable", None)[1] == token_map.role_id(
        "goal_unreachable"
    )
    decoded = token_map.decode_ids(ids)
    assert decoded.kind == "trajectory"
    assert decoded.waypoints_m is not None
    assert np.abs(decoded.waypoints_m - wp).max() <= 15 / 64
    assert token_map.decode_ids(reached).kind == "goal_reached"
    assert token_map.decode_ids(ids[:10]).kind == "invalid"
    with pytest.raises(GemNavModelError, match="null"):
        token_map.target_ids("trajectory", None)


def test_mapping_json_round_trip_and_mismatch(token_map: TokenMap, tmp_path) -> None:
    path = tmp_path / "map.json"
    token_map.save(path)
    assert TokenMap.load(path) == token_map
    obj = token_map.to_json()
    obj["value_bins"][3]["id"] += 1000
    other = TokenMap.from_json(obj)
    with pytest.raises(GemNavModelError, match="differs from the model's tokenizer in 1 of 69"):
        token_map.check_same(other, "adapter X")
