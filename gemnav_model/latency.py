"""``gemnav-bench latency``: baseline vs optimised policy steps (paper, latency appendix).

    gemnav-bench latency --model DIR [--adapter RUN] [--runs N] [--warmup N] [--json]
    gemnav-bench latency --random-e2b --device cuda --dtype bf16   # E2B shapes, random weights
    gemnav-bench latency --tiny                                     # builds the tiny checkpoint

Each configuration (goal input pose-only or pose+ego image, history h = 0, 2, 4) runs
``Policy.step`` on synthetic 1280x720 camera frames (a new current frame every step, a fixed goal
image, as on the robot) in two modes: ``baseline`` (dynamic KV cache, eager, the vision tower on
every image every step) and ``optimized`` (one static KV cache reused by every configuration,
the decode step compiled, the goal image's features computed once). Times are whole steps
(preprocessing to parsed output), ``--warmup`` runs dropped (compilation happens there), then
mean, median and p95 over ``--runs``. The header says which optimisations ``optimized`` holds
on the device; a verdict line per configuration gives optimized/baseline and whether the
tokens agree (stderr with ``--json``, whose stdout is JSON lines only). On CPU the static cache
without compilation is not faster than the dynamic cache (eager kernels either way, plus a
separate vision pass); the gain there comes from the compiled decode step, hence
``--compile on`` by default. Without a trained adapter (random or untrained
weights) every end token is suppressed so that both modes decode the full 18 tokens.

``--random-e2b`` builds Gemma-4-E2B's architecture as transformers' converter defines it
(text: 35 layers, hidden 1536, 20 KV-shared layers, double-wide MLP, per-layer inputs 256, vocab
262144; vision: 16 layers, hidden 768), without the audio tower, with random weights, directly
on the device. Its tokenizer and image processor are the tiny checkpoint's (280 soft-token
budget: 256 soft tokens per 224x224 view, as E2B); that character-level tokenizer writes the
prompt text in ~3x more tokens than Gemma's, which lengthens only the prefill.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gemnav_data.cliopts import HelpFormatter, add_dtype_device, add_version
from gemnav_data.errors import GemNavDataError
from gemnav_data.manifest import MODALITY_EGO_POSE, MODALITY_POSE
from gemnav_data.progress import Progress
from gemnav_model.errors import GemNavModelError
from gemnav_model.loading import load_processor, resolve_device, resolve_dtype
from gemnav_model.policy import Policy
from gemnav_model.prompt import PromptInputs, encode
from gemnav_model.quantize import QUANT_SCHEMES, quantize_model
from gemnav_model.tokens import TokenMap

GOALS = {"pose": MODALITY_POSE, "pose+ego": MODALITY_EGO_POSE}
CAMERA_HW = (720, 1280)
E2B_SOFT_TOKENS = 280
N_FRAME_POOL = 8
VERDICT_MARGIN = 0.03  # a mean ratio within 3% of 1 is run-to-run noise on a shared machine


# --- the real E2B architecture with random weights --------------------------------------------


def e2b_config(
    tokenizer: Any, n_layers: int = 35, n_kv_shared: int = 20, vision_layers: int = 16
) -> Any:
    """Gemma-4-E2B (converter values, no audio) with the special ids of ``tokenizer``.

    The converter's ``num_global_key_value_heads=None``, vision ``global_head_dim=64`` (= its
    head_dim), ``default_output_length`` and ``vision_soft_tokens_per_image`` (280) are not
    fields of the 5.23 configs; the 280-token budget lives in the image processor here.

    ``n_layers``/``n_kv_shared``/``vision_layers`` shrink it for a CPU smoke run only.
    """
    from transformers import Gemma4Config, Gemma4TextConfig, Gemma4VisionConfig

    from gemnav_model.tiny import tiny_config

    ids = tiny_config(tokenizer)  # the tokenizer's image/audio/video ids, set as tiny.py does
    rope = {
        "full_attention": {
            "rope_theta": 1_000_000.0,
            "rope_type": "proportional",
            "partial_rotary_factor": 0.25,
        },
        "sliding_attention": {"rope_theta": 10_000.0, "rope_type": "default"},
    }
    if n_layers % 5:
        raise GemNavModelError(
            f"E2B layers come in groups of 5 (4 sliding + 1 full), got {n_layers}"
        )
    text = Gemma4TextConfig(
        hidden_size=1536,
        hidden_size_per_layer_input=256,
        intermediate_size=4 * 1536,
        num_hidden_layers=n_layers,
        layer_types=(["sliding_attention"] * 4 + ["full_attention"]) * (n_layers // 5),
        num_attention_heads=8,
        num_key_value_heads=1,
        attention_k_eq_v=False,
        use_bidirectional_attention=None,
        num_kv_shared_layers=n_kv_shared,
        use_double_wide_mlp=True,
        final_logit_softcapping=30.0,
        rope_parameters=rope,
        pad_token_id=tokenizer.pad_token_id,
        eos_token_id=tokenizer.eos_token_id,
        bos_token_id=tokenizer.bos_token_id,
    )
    vision = Gemma4VisionConfig(
        hidden_size=768,
        intermediate_size=3072,
        num_hidden_layers=vision_layers,
        num_attention_heads=12,
        num_key_value_heads=12,
        head_dim=64,
        pooling_kernel_size=3,
        use_clipped_linears=True,
    )
    return Gemma4Config(
        text_config=text,
        vision_config=vision,
        audio_config=None,
        image_token_id=ids.image_token_id,
        boi_token_id=ids.boi_token_id,
        eoi_token_id=ids.eoi_token_id,
        audio_token_id=ids.audio_token_id,
        boa_token_id=ids.boa_token_id,
        eoa_token_index=ids.eoa_token_index,
        video_token_id=ids.video_token_id,
    )


def random_e2b(
    tokenizer: Any, device: str, dtype: torch.dtype, seed: int = 0, **shrink: int
) -> Any:
    """Random-init E2B built on ``device`` (no 10 GB host copy)."""
    from transformers import Gemma4ForConditionalGeneration

    cfg = e2b_config(tokenizer, **shrink)
    torch.manual_seed(seed)
    with torch.device(device):
        model = Gemma4ForConditionalGeneration._from_config(cfg, dtype=dtype)
    return model.eval()


def tiny_assets(tmp: Path, max_soft_tokens: int | None = None) -> Path:
    """The tiny checkpoint in ``tmp`` (its tokenizer and image processor serve --random-e2b)."""
    from gemnav_model.tiny import TINY_MAX_SOFT_TOKENS, make_tiny

    return make_tiny(tmp / "tiny", max_soft_tokens=max_soft_tokens or TINY_MAX_SOFT_TOKENS)


def build_policy(args: argparse.Namespace, tmp: Path) -> tuple[Policy, str]:
    compile_flag = args.compile == "on"
    if args.random_e2b:
        processor = load_processor(tiny_assets(tmp, E2B_SOFT_TOKENS))
        token_map = TokenMap.from_tokenizer(processor.tokenizer)
        shrink = {"n_layers": 10, "n_kv_shared": 4, "vision_layers": 2} if args.shrink_e2b else {}
        model = random_e2b(
            processor.tokenizer, args.device, resolve_dtype(args.device, args.dtype), **shrink
        )
        label = "random-init E2B" + (
            " (shrunk: 10 text, 2 vision layers)" if args.shrink_e2b else ""
        )
        policy = Policy(
            model, processor, token_map, optimized=True, compile=compile_flag, force_full=True
        )
        return policy, label
    model_dir = args.model if args.model is not None else tiny_assets(tmp)
    force = args.adapter is None if args.force_full == "auto" else args.force_full == "on"
    policy = Policy.load(
        model_dir,
        args.adapter,
        device=args.device,
        dtype=args.dtype,
        optimized=True,
        compile=compile_flag,
        force_full=force,
    )
    return policy, f"{'tiny' if args.model is None else model_dir}" + (
        f" + {args.adapter}" if args.adapter else ""
    )


# --- measuring -------------------------------------------------------------------------------


def frames(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    return [rng.integers(0, 256, (*CAMERA_HW, 3), dtype=np.uint8) for _ in range(n)]


def summary(times_ms: Sequence[float]) -> dict[str, float]:
    t = np.asarray(times_ms, np.float64)
    return {
        "mean_ms": float(t.mean()),
        "median_ms": float(np.median(t)),
        "p95_ms": float(np.percentile(t, 95)),
        "min_ms": float(t.min()),
    }


def _step(
    policy: Policy, goal: str, h: int, k: int, pool: list[np.ndarray], goal_image: np.ndarray
) -> Any:
    """Control step k: a new current frame (and history) from the pool, the fixed goal."""
    return policy.step(
        pool[k % len(pool)],
        goal_image=goal_image if goal == "pose+ego" else None,
        goal_xy=(4.0, -1.0),
        history=[pool[(k + 1 + j) % len(pool)] for j in range(h)],
    )


def measure(
    policies: dict[str, Policy],
    goal: str,
    h: int,
    runs: int,
    warmup: int,
    pool: list[np.ndarray],
    goal_image: np.ndarray,
) -> dict[str, dict[str, Any]]:
    """Per mode: ``warmup`` steps alone (peak memory is taken there), then ``runs`` timed steps
    with the modes interleaved (alternating order), so that load from other processes on a
    shared machine falls on both alike. Step k gets the same inputs in every mode, so the tokens
    of every step (warm-up and timed) are compared across modes."""
    out: dict[str, dict[str, Any]] = {}
    tokens: dict[str, list[tuple[int, ...]]] = {m: [] for m in policies}
    for mode, pol in policies.items():
        cuda = pol.model.device.type == "cuda"
        if cuda:
            torch.cuda.reset_peak_memory_stats(pol.model.device)
        for k in range(max(warmup, 1)):
            tokens[mode].append(_step(pol, goal, h, k, pool, goal_image).raw_tokens)
        out[mode] = {}
        if cuda:
            out[mode]["peak_mem_gib"] = torch.cuda.max_memory_allocated(pol.model.device) / 2**30
    times: dict[str, list[float]] = {m: [] for m in policies}
    parts: dict[str, list[list[float]]] = {m: [] for m in policies}
    order = list(policies)
    start = max(warmup, 1)
    for k in range(runs):
        for mode in order if k % 2 == 0 else order[::-1]:
            res = _step(policies[mode], goal, h, start + k, pool, goal_image)
            times[mode].append(res.timings_ms["total_ms"])
            tokens[mode].append(res.raw_tokens)
            parts[mode].append(
                [res.timings_ms[n] for n in ("encode_ms", "vision_ms", "generate_ms")]
            )
    n_steps = len(next(iter(tokens.values())))
    equal_steps = sum(len({tuple(tokens[m][k]) for m in policies}) == 1 for k in range(n_steps))
    for mode in policies:
        means = np.mean(parts[mode], axis=0).tolist()
        lengths = [len(t) for t in tokens[mode]]
        out[mode].update(summary(times[mode]))
        out[mode].update(
            zip(("encode_mean_ms", "vision_mean_ms", "generate_mean_ms"), means, strict=True)
        )
        out[mode].update(
            n_tokens=int(np.median(lengths)),
            n_tokens_min=min(lengths),
            n_tokens_max=max(lengths),
            tokens_match_baseline=equal_steps == n_steps,
            steps_tokens_equal=equal_steps,
            steps_compared=n_steps,
        )
    return out


def longest_prompt(policy: Policy, h_max: int) -> int:
    img = np.zeros((policy.image_size, policy.image_size, 3), np.uint8)
    inputs = PromptInputs([img] * h_max, img, img, np.zeros(2), MODALITY_EGO_POSE)
    return int(encode(inputs, policy.token_map, policy.processor)["input_ids"].numel())


def latency(args: argparse.Namespace) -> int:
    if args.threads:
        torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory(prefix="gemnav-bench-") as tmp:
        policy, label = build_policy(args, Path(tmp))
        device = str(policy.model.device)
        if policy.model.device.type == "cuda":
            device += f" ({torch.cuda.get_device_name(policy.model.device)})"
        rng = np.random.default_rng(args.seed)
        pool, goal_image = frames(rng, N_FRAME_POOL), frames(rng, 1)[0]
        # One static cache for the longest prompt: every configuration decodes into the same
        # buffers, so the compiled decode step is one graph.
        policy.reserve_cache(longest_prompt(policy, max(args.histories)))
        # Compile every prompt shape before anything is timed: the first shapes are compiled
        # static, then torch recompiles once with dynamic sizes; none of that is latency.
        bar = Progress(len(args.goals) * len(args.histories), "gemnav-bench latency", "config")
        if policy.compile:
            bar.write("gemnav-bench: compiling the decode step for each prompt shape (untimed)")
            for goal in args.goals:
                for h in args.histories:
                    _step(policy.variant(optimized=True, history=h), goal, h, 0, pool, goal_image)
        rows = []
        configs = [(goal, h) for goal in args.goals for h in args.histories]
        for i, (goal, h) in enumerate(configs):
            config = f"{goal} h={h}"
            bar.write(
                f"gemnav-bench: [{i + 1}/{len(configs)}] {config}: {args.warmup} warm-up + "
                f"{args.runs} timed steps per mode"
            )
            policies = {
                "baseline": policy.variant(optimized=False, history=h, compile=False),
                "optimized": policy.variant(optimized=True, history=h, compile=policy.compile),
            }
            res = measure(policies, goal, h, args.runs, args.warmup, pool, goal_image)
            for mode, pol in policies.items():
                rows.append(
                    {
                        "config": config,
                        "mode": mode,
                        **res[mode],
                        "device": device,
                        "model": label,
                        "dtype": str(policy.model.dtype).replace("torch.", ""),
                        "compiled": pol.compile,
                        "runs": args.runs,
                        "warmup": args.warmup,
                    }
                )
            rows[-1]["speedup"] = rows[-2]["mean_ms"] / rows[-1]["mean_ms"]
            rows[-1]["speedup_median"] = rows[-2]["median_ms"] / rows[-1]["median_ms"]
            rows[-1]["ratio_mean"] = 1 / rows[-1]["speedup"]  # optimized / baseline
            rows[-1]["ratio_median"] = 1 / rows[-1]["speedup_median"]
            if args.json:
                print(json.dumps(rows[-2]), flush=True)
                print(json.dumps(rows[-1]), flush=True)
            bar.write(verdict(rows[-2], rows[-1]))
            bar.update(1)
        bar.close()
        what = optimizations(policy.compile, policy.model.device.type)
        quant_rows, skipped = quantized_rows(args, policy, configs, pool, goal_image, rows)
    for line in skipped:
        print(line, file=sys.stderr)
    if args.json:
        for r in quant_rows:
            print(json.dumps(r), flush=True)
        print(what, file=sys.stderr)
    else:
        print(table(rows + quant_rows, what))
        print()
        print("\n".join(verdict(b, o) for b, o in zip(rows[::2], rows[1::2], strict=True)))
    return 0


def quantized_rows(
    args: argparse.Namespace,
    policy: Policy,
    configs: list[tuple[str, int]],
    pool: list[np.ndarray],
    goal_image: np.ndarray,
    rows: list[dict[str, Any]],
) -> tuple[list[dict[str, Any]], list[str]]:
    """With ``--quantize S``: the optimized path again on S-quantized weights (the model is
    quantized in place after every other row is measured), or a line saying why it is skipped."""
    if not args.quantize:
        return [], []
    reason = quantize_model(policy.model, args.quantize)
    if reason is not None:
        return [], [f"gemnav-bench: --quantize {args.quantize} skipped: {reason}"]
    out = []
    for i, (goal, h) in enumerate(configs):
        config = f"{goal} h={h}"
        print(f"gemnav-bench: [{i + 1}/{len(configs)}] {config} {args.quantize}", file=sys.stderr)
        mode = f"optimized {args.quantize}"
        pol = policy.variant(optimized=True, history=h, compile=policy.compile)
        res = measure({mode: pol}, goal, h, args.runs, args.warmup, pool, goal_image)[mode]
        base = next(r for r in rows if r["config"] == config and r["mode"] == "baseline")
        out.append(
            {
                **{k: v for k, v in base.items() if k in ("device", "model", "dtype", "runs")},
                "config": config,
                "mode": mode,
                **res,
                "warmup": args.warmup,
                "compiled": pol.compile,
                "quantize": args.quantize,
                "tokens_match_baseline": None,  # quantized weights change the numerics
                "speedup": base["mean_ms"] / res["mean_ms"],
                "speedup_median": base["median_ms"] / res["median_ms"],
            }
        )
        out[-1].pop("steps_compared", None)
    return out, []


def optimizations(compiled: bool, device_type: str) -> str:
    """What ``optimized`` means in this run: the header line of the table."""
    parts = [
        "static KV cache (one buffer for every configuration, reset per step)",
        "goal-image features computed once and reused (pose+ego configurations)",
        "decode step compiled with torch.compile"
        if compiled
        else "decode step NOT compiled (--compile off)",
    ]
    text = f"optimized on {device_type} = " + " + ".join(parts)
    if device_type == "cpu" and not compiled:
        text += (
            "; on CPU the static cache alone is not faster than the dynamic one: use --compile on"
        )
    return text


def verdict(base: dict[str, Any], opt: dict[str, Any]) -> str:
    """One line per configuration: the optimized/baseline ratio of the medians (robust to the
    load spikes of a shared machine) and whether every step's tokens agree."""
    ratio = opt["median_ms"] / base["median_ms"]
    faster = (
        "optimized faster"
        if ratio < 1 - VERDICT_MARGIN
        else "optimized slower"
        if ratio > 1 + VERDICT_MARGIN
        else f"no clear difference: within {VERDICT_MARGIN:.0%}"
    )
    n_eq, n_all = opt["steps_tokens_equal"], opt["steps_compared"]
    same = (
        f"yes, on all {n_all} steps"
        if opt["tokens_match_baseline"]
        else f"NO on {n_all - n_eq} of {n_all} steps (a bug: the optimisations must not change "
        "tokens)"
    )
    lengths = {base["n_tokens_min"], base["n_tokens_max"], opt["n_tokens_min"], opt["n_tokens_max"]}
    length = (
        f"{base['n_tokens']} tokens every step"
        if len(lengths) == 1
        else f"output lengths differ ({sorted(lengths)} tokens): not comparable, "
        "use --force-full on"
    )
    return (
        f"verdict {opt['config']}: optimized/baseline {ratio:.2f}x median "
        f"({opt['mean_ms'] / base['mean_ms']:.2f}x mean; {faster}); tokens equal: {same}; "
        f"{length}"
    )


def table(rows: Sequence[dict[str, Any]], what: str = "") -> str:
    head = (
        f"model: {rows[0]['model']}  device: {rows[0]['device']}  dtype: {rows[0]['dtype']}  "
        f"runs: {rows[0]['runs']} after {rows[0]['warmup']} warm-up\n"
        + (f"{what}\n" if what else "")
    )
    lines = [
        head,
        "| config | mode | mean ms | median ms | p95 ms | vision ms | generate ms "
        "| opt/base (median / mean) "
        "| tokens | tokens equal |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = (
            f"{1 / r['speedup_median']:.2f}x / {1 / r['speedup']:.2f}x" if "speedup" in r else ""
        )
        match = r.get("tokens_match_baseline")
        same = (
            "n/a"
            if match is None
            else f"{r['steps_tokens_equal']}/{r['steps_compared']}"
            if "steps_compared" in r
            else ("yes" if match else "NO")
        )
        lines.append(
            f"| {r['config']} | {r['mode']}{' (compiled)' if r['compiled'] else ''} | "
            f"{r['mean_ms']:.1f} | "
            f"{r['median_ms']:.1f} | {r['p95_ms']:.1f} | {r['vision_mean_ms']:.1f} | "
            f"{r['generate_mean_ms']:.1f} | {ratio} | {r['n_tokens']} | {same} |"
        )
    return "\n".join(lines)


# --- command line ----------------------------------------------------------------------------


def _int_list(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def add_latency_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group()
    src.add_argument("--model", type=Path, help="base checkpoint folder (default: --tiny)")
    src.add_argument(
        "--random-e2b",
        action="store_true",
        help="real E2B architecture, random weights, on --device",
    )
    src.add_argument(
        "--tiny",
        action="store_true",
        help="build the tiny checkpoint in a temp folder (the default)",
    )
    p.add_argument("--adapter", type=Path, help="RUN_DIR of gemnav-train (default: none)")
    p.add_argument("--runs", type=int, default=50, help="timed steps per configuration and mode")
    p.add_argument(
        "--warmup", type=int, default=5, help="untimed steps first (compilation happens here)"
    )
    p.add_argument(
        "--json", action="store_true", help="one JSON object per line per configuration and mode"
    )
    add_dtype_device(p)
    p.add_argument(
        "--compile",
        choices=("on", "off"),
        default="on",
        help="compile the optimised decode step (on CPU the first step takes ~30 s)",
    )
    p.add_argument(
        "--force-full",
        choices=("auto", "on", "off"),
        default="on",
        help="suppress end tokens so both modes decode 18 tokens every step, so goal-input and "
        "history configurations are comparable (default on; auto: on without an adapter)",
    )
    p.add_argument(
        "--quantize",
        choices=QUANT_SCHEMES,
        help="one more row per configuration: the optimized path on int8/int4 weight-only "
        "quantized weights (torchao; skipped with a message where it cannot run) (default: none)",
    )
    p.add_argument(
        "--histories", type=_int_list, default=[0, 2, 4], help="history depths, comma-separated"
    )
    p.add_argument(
        "--goals",
        type=lambda s: s.split(","),
        default=list(GOALS),
        help="goal inputs, comma-separated: pose and/or pose+ego",
    )
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic camera frames")
    p.add_argument(
        "--shrink-e2b", action="store_true", help=argparse.SUPPRESS
    )  # CPU smoke of --random-e2b


def _validate(args: argparse.Namespace) -> None:
    problems = []
    if args.runs < 1 or args.warmup < 0:
        problems.append(f"--runs must be >= 1 and --warmup >= 0, got {args.runs}/{args.warmup}")
    bad = [g for g in args.goals if g not in GOALS]
    if bad:
        problems.append(f"--goals {bad} unknown (valid: {list(GOALS)})")
    if not args.histories or min(args.histories) < 0:
        problems.append(f"--histories must be depths >= 0, got {args.histories}")
    if args.random_e2b and args.adapter is not None:
        problems.append("--random-e2b takes no --adapter (its weights are random)")
    try:
        args.device = resolve_device(args.device)
    except GemNavModelError as exc:
        problems.append(f"--device: {exc}")
    if problems:
        raise GemNavModelError("; ".join(problems))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="gemnav-bench", description="GemNav benchmarks", formatter_class=HelpFormatter
    )
    add_version(parser)
    sub = parser.add_subparsers(dest="command", required=True)
    lat = sub.add_parser(
        "latency",
        help="baseline vs optimised policy latency",
        description=__doc__,
        formatter_class=HelpFormatter,
    )
    add_version(lat, "gemnav-bench latency")
    add_latency_arguments(lat)
    args = parser.parse_args(argv)
    try:
        _validate(args)
        return latency(args)
    except GemNavDataError as exc:
        print(f"gemnav-bench {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt:
        print(f"gemnav-bench {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
