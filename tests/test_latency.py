"""``gemnav-bench latency``: a smoke run of the CLI on the tiny model, and the E2B build."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from gemnav_model.latency import E2B_SOFT_TOKENS, main, random_e2b, tiny_assets
from gemnav_model.loading import load_processor
from gemnav_model.lora import LoraSettings, apply_lora, count_trainable, expected_trainable_params


def test_latency_cli_smoke(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["latency", "--tiny", "--runs", "2", "--warmup", "1", "--histories", "0"]
    argv += ["--goals", "pose", "--compile", "off", "--json"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    rows = [json.loads(line) for line in captured.out.splitlines()]  # stdout: JSON lines only
    assert [r["mode"] for r in rows] == ["baseline", "optimized"]
    for r in rows:
        assert r["config"] == "pose h=0" and r["device"] == "cpu" and r["runs"] == 2
        for key in ("mean_ms", "median_ms", "p95_ms"):
            assert math.isfinite(r[key]) and r[key] > 0
        assert r["median_ms"] <= r["p95_ms"]
        assert r["tokens_match_baseline"] is True and r["n_tokens"] == 18  # full decode forced
    assert rows[1]["compiled"] is False
    assert rows[1]["ratio_mean"] == pytest.approx(rows[1]["mean_ms"] / rows[0]["mean_ms"])
    # The verdict and what "optimized" holds here go to stderr beside the JSON.
    assert "verdict pose h=0: optimized/baseline" in captured.err
    assert "tokens equal: yes" in captured.err
    assert "optimized on cpu = static KV cache" in captured.err
    assert "decode step NOT compiled (--compile off)" in captured.err


def test_random_e2b_lora_shape_on_meta_device(tmp_path: Path) -> None:
    """The --random-e2b architecture with LoRA, built on the meta device (no weights in memory):
    the facts of notes/gemma4.md, 205 wrapped modules and 48,316,416 trainable parameters."""
    processor = load_processor(tiny_assets(tmp_path, E2B_SOFT_TOKENS))
    model = random_e2b(processor.tokenizer, "meta", torch.bfloat16)
    text = model.config.get_text_config()
    assert (text.num_hidden_layers, text.hidden_size, text.vocab_size) == (35, 1536, 262144)
    peft_model = apply_lora(model, LoraSettings())
    wrapped = [n for n, m in peft_model.named_modules() if hasattr(m, "lora_A") and len(m.lora_A)]
    assert len(wrapped) == 205
    assert all(".language_model." in n for n in wrapped)
    assert count_trainable(peft_model) == 48_316_416 == expected_trainable_params(text, 32)
    assert {p.device.type for p in peft_model.parameters()} == {"meta"}


def test_every_step_is_compared_and_quantize_is_a_row_or_a_reason(
    capsys: pytest.CaptureFixture[str],
) -> None:
    argv = ["latency", "--tiny", "--runs", "2", "--warmup", "1", "--histories", "0"]
    argv += ["--goals", "pose", "--compile", "off", "--json", "--quantize", "int4"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    rows = [json.loads(line) for line in captured.out.splitlines()]
    opt = rows[1]
    # 1 warm-up + 2 timed steps, each compared token by token, each 18 tokens long
    assert (opt["steps_compared"], opt["steps_tokens_equal"]) == (3, 3)
    assert opt["n_tokens_min"] == opt["n_tokens_max"] == 18
    assert "tokens equal: yes, on all 3 steps; 18 tokens every step" in captured.err
    assert "gemnav-bench: [1/1] pose h=0" in captured.err  # progress per configuration
    # int4 weight-only has no CPU kernel (or torchao is missing): skipped with the reason.
    assert "--quantize int4 skipped:" in captured.err and len(rows) == 2


def test_quantize_int8_row_with_torchao(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("torchao")
    argv = ["latency", "--tiny", "--runs", "1", "--warmup", "1", "--histories", "0"]
    argv += ["--goals", "pose", "--compile", "off", "--json", "--quantize", "int8"]
    assert main(argv) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["mode"] for r in rows] == ["baseline", "optimized", "optimized int8"]
    assert rows[2]["quantize"] == "int8" and rows[2]["tokens_match_baseline"] is None
    assert rows[2]["n_tokens"] == 18


def test_verdict_is_on_the_median() -> None:
    from gemnav_model.latency import verdict

    def row(mean: float, median: float) -> dict[str, object]:
        return {
            "config": "pose h=0",
            "mean_ms": mean,
            "median_ms": median,
            "n_tokens": 18,
            "n_tokens_min": 18,
            "n_tokens_max": 18,
            "tokens_match_baseline": True,
            "steps_tokens_equal": 5,
            "steps_compared": 5,
        }

    # one slow outlier makes the baseline's mean large; its median is what counts
    text = verdict(row(200.0, 100.0), row(120.0, 120.0))
    assert "1.20x median" in text and "optimized slower" in text
