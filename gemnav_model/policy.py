"""The robot-facing policy: load once, then one ``step`` per control cycle.

    policy = Policy.load("models/gemma-4-E2B-it", "runs/scand_d_h0_p4", device="cuda")
    out = policy.step(frame_bgr, goal_xy=(4.0, -1.0))           # pose goal (modality 4)
    out = policy.step(frame_bgr, goal_image=goal_bgr)           # image goal (6)
    out = policy.step(frame_bgr, goal_image=goal_bgr, goal_xy=(4.0, -1.0))  # both (5)
    out = policy.step(jpeg_bytes, goal_image="goal.jpg", goal_xy=(4.0, -1.0))  # JPEG in
    if out.goal_reached: ...; elif out.kind == "trajectory": follow(out.waypoints_m)  # (8, 2) m

Preprocessing and prompt are the training ones, with the run's crop mode, image size and token
mapping (``prompt.encode``). Each image is JPEG bytes or a JPEG file path, decoded by
``images.decode_view`` exactly as training and the evaluator decode frame-store files, or a raw
HxWx3 uint8 array from a live camera (BGR, as from cv2, unless ``bgr=False``), prepared by
``images.prepare_view`` from the full-resolution pixels: on a frame at least twice the model
size the two differ by a level or two per pixel (training decodes at reduced scale), so feed
JPEG bytes where the camera gives them and bit-identical preprocessing matters (inputs.py).
The modality follows from the goals given: image only 6, coordinate only 4, both 5, neither an
error.

Documented behaviour on unusual input:

- ``history`` must hold exactly the policy's window ``h`` frames, oldest first (the adapter's
  depth, or the ``history=`` given to ``load`` for an unmatched-window run). At start-up, when
  fewer past frames exist, repeat the oldest one (training clamps indices at frame 0).
- A goal coordinate outside the value bins' range [-15, 15] m is clamped to it; the output says
  so (``goal_clamped``, ``warnings``) and a ``UserWarning`` is issued.
- Images must be HxWx3 uint8 arrays or whole JPEGs, at least ``inputs.MIN_SIDE_PX`` on each
  side, history frames the current frame's size; anything else is a ``GemNavModelError``
  naming the image.
- History spacing: the run folder records the seconds between history frames of each corpus
  it was trained on (``history_stride_s``; SCAND 0.05 s, a 2 Hz stream 0.5 s). Pass the
  deployment spacing as ``step(..., history_spacing_s=...)`` (or call
  ``check_history_spacing``): when it differs from every recorded one by more than 25%, a
  ``UserWarning`` says so (the model saw past frames at another time offset).
- An output that is neither a trajectory nor a stop sequence is ``kind == "invalid"`` with no
  waypoints: the caller should hold position and step again.

Optimisations (paper, "Deployment-path Optimizations"), both on by default (``optimized=True``)
and neither changing the predicted tokens: (1) a static KV cache allocated once and reused, with
the decode step compiled into one graph (``compile``: default on CUDA, off on CPU where
``torch.compile`` takes tens of seconds to warm up); (2) the goal image's visual features
computed once and reused while the goal image (hashed bytes + crop) does not change, fed to
the model through ``mm_encoder_outputs``.
"""

from __future__ import annotations

import time
import warnings
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gemnav_data.manifest import (
    N_WAYPOINTS,
    TARGET_REACHED,
    TARGET_TRAJECTORY,
    TARGET_UNREACHABLE,
)
from gemnav_model.errors import GemNavModelError
from gemnav_model.generation import (
    DECODE_MODES,
    GenerateOptions,
    Prediction,
    generate,
    parse_generation,
    stop_ids,
)
from gemnav_model.images import CROP_MODES
from gemnav_model.inputs import (
    Frame,
    ImageInput,
    as_frame,
    check_history,
    digest,
    frame_key,
    goal_coordinate,
    modality_of,
    view,
)
from gemnav_model.loading import (
    load_model,
    load_processor,
    model_fingerprint,
    resolve_device,
    resolve_dtype,
)
from gemnav_model.lora import LoraSettings, apply_lora, load_adapter_weights, read_adapter_config
from gemnav_model.prompt import PromptInputs, encode, has_goal_image
from gemnav_model.run import check_compatible, read_run_info
from gemnav_model.tokens import BOUND_M, TokenMap

DEFAULT_IMAGE_SIZE = 224
DEFAULT_CROP = "stretch"
GOAL_CACHE_SIZE = 4


@dataclass(frozen=True)
class PolicyOutput:
    """One control step's answer."""

    kind: str  # trajectory | goal_reached | goal_unreachable | invalid
    waypoints_m: np.ndarray | None  # (8, 2) body frame at t (x forward, y left), the chosen decode
    waypoints_snapped_m: np.ndarray | None
    waypoints_continuous_m: np.ndarray | None
    raw_tokens: tuple[int, ...]
    raw_text: str
    modality: int
    history: int
    goal_xy_m: np.ndarray | None  # the coordinate as written in the prompt (after clamping)
    goal_clamped: bool
    goal_features_reused: bool
    warnings: tuple[str, ...]
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def goal_reached(self) -> bool:
        return self.kind == TARGET_REACHED

    @property
    def goal_unreachable(self) -> bool:
        return self.kind == TARGET_UNREACHABLE

    @property
    def is_stop(self) -> bool:
        return self.kind in (TARGET_REACHED, TARGET_UNREACHABLE)

    @property
    def valid(self) -> bool:
        return self.kind in (TARGET_TRAJECTORY, TARGET_REACHED, TARGET_UNREACHABLE)


def _as_xy(wp: np.ndarray | None) -> np.ndarray | None:
    return None if wp is None else np.asarray(wp, np.float64).reshape(N_WAYPOINTS, 2)


class _Runtime:
    """State the optimised path keeps between steps; shared by variants over one model."""

    def __init__(self) -> None:
        self.cache: Any = None
        self.cache_len = 0
        self.goal_feats: OrderedDict[str, tuple[torch.Tensor, ...]] = OrderedDict()
        self.goal_views: OrderedDict[str, np.ndarray] = OrderedDict()


class Policy:
    """A loaded model + processor + token mapping, with the run's preprocessing settings."""

    def __init__(
        self,
        model: Any,
        processor: Any,
        token_map: TokenMap,
        *,
        crop: str = DEFAULT_CROP,
        image_size: int = DEFAULT_IMAGE_SIZE,
        history: int = 0,
        trained_history: int | None = None,
        optimized: bool = True,
        compile: bool | None = None,
        decode: str = "continuous",
        force_full: bool = False,
        bgr: bool = True,
        run_info: dict[str, Any] | None = None,
        _runtime: _Runtime | None = None,
    ) -> None:
        problems = []
        if crop not in CROP_MODES:
            problems.append(f"crop mode {crop!r} (valid: {CROP_MODES})")
        if decode not in DECODE_MODES:
            problems.append(f"decode mode {decode!r} (valid: {DECODE_MODES})")
        if history < 0:
            problems.append(f"history window {history} (must be >= 0)")
        if problems:
            raise GemNavModelError("Policy: invalid " + "; ".join(problems))
        self.model, self.processor, self.token_map = model, processor, token_map
        self.crop, self.image_size, self.history, self.decode, self.bgr = (
            crop,
            image_size,
            history,
            decode,
            bgr,
        )
        self.trained_history = history if trained_history is None else trained_history
        self.optimized = optimized
        cuda = model.device.type == "cuda"
        self.compile = bool(optimized and (cuda if compile is None else compile))
        self.options = GenerateOptions(force_full=force_full, compile=self.compile)
        self.run_info = run_info
        self._end_ids = stop_ids(model, token_map)
        self._rt = _runtime or _Runtime()

    # --- construction ------------------------------------------------------------------------
    @classmethod
    def load(
        cls,
        model_dir: str | Path | None = None,
        adapter_dir: str | Path | None = None,
        *,
        device: str = "auto",
        dtype: str | None = None,
        optimized: bool = True,
        compile: bool | None = None,
        history: int | None = None,
        decode: str = "continuous",
        force_full: bool = False,
        bgr: bool = True,
    ) -> Policy:
        """Load the base model folder (default: the one recorded with the adapter) and adapter.

        Refuses an adapter whose recorded base-model fingerprint or token mapping differs from
        the model's. ``history`` overrides the adapter's window (the unmatched-window runs).
        """
        dev = resolve_device(device)  # before any work: a CPU-only torch says what to do
        info = read_run_info(adapter_dir) if adapter_dir is not None else None
        if model_dir is None:
            if info is None:
                raise GemNavModelError(
                    "Policy.load: give a model folder, an adapter run folder, or both"
                )
            model_dir = info["base_model"]["path"]
        model_dir = Path(model_dir)
        soft = int(info.get("max_soft_tokens") or 0) if info else 0
        processor = load_processor(model_dir, max_soft_tokens=soft or None)
        token_map = TokenMap.from_tokenizer(processor.tokenizer, source=f"{model_dir} tokenizer")
        if adapter_dir is not None:
            info = check_compatible(adapter_dir, model_fingerprint(model_dir), token_map)
        model = load_model(model_dir, device=dev, dtype=resolve_dtype(dev, dtype))
        if info is not None and adapter_dir is not None:
            # The LoRA shape as peft saved it; load_adapter_weights then checks the tensors.
            peft_cfg = read_adapter_config(adapter_dir)
            settings = LoraSettings(
                rank=peft_cfg["r"],
                alpha=peft_cfg["lora_alpha"],
                dropout=float(peft_cfg.get("lora_dropout", 0.0)),
            )
            peft_model = apply_lora(model, settings)
            load_adapter_weights(peft_model, adapter_dir, settings)
            # LoRA layers are injected in place: the wrapped model computes base + adapter.
            model = peft_model.get_base_model()  # type: ignore[assignment]
        model.eval()
        trained_h = int(info["history"]) if info else 0
        return cls(
            model,
            processor,
            token_map,
            crop=str(info.get("crop", DEFAULT_CROP)) if info else DEFAULT_CROP,
            image_size=int(info.get("image_size", DEFAULT_IMAGE_SIZE))
            if info
            else DEFAULT_IMAGE_SIZE,
            history=trained_h if history is None else int(history),
            trained_history=trained_h,
            optimized=optimized,
            compile=compile,
            decode=decode,
            force_full=force_full,
            bgr=bgr,
            run_info=info,
        )

    def variant(
        self,
        *,
        optimized: bool,
        compile: bool | None = None,
        force_full: bool | None = None,
        history: int | None = None,
    ) -> Policy:
        """Another policy over the same model (baseline vs optimised, another window)."""
        return Policy(
            self.model,
            self.processor,
            self.token_map,
            crop=self.crop,
            image_size=self.image_size,
            history=self.history if history is None else history,
            trained_history=self.trained_history,
            optimized=optimized,
            compile=compile,
            decode=self.decode,
            force_full=self.options.force_full if force_full is None else force_full,
            bgr=self.bgr,
            run_info=self.run_info,
            _runtime=self._rt,
        )

    # --- the robot API -----------------------------------------------------------------------
    def check_history_spacing(self, spacing_s: float, tolerance: float = 0.25) -> str | None:
        """Warn (and return the message) when ``spacing_s`` between the history frames given
        differs from every spacing the run was trained with by more than ``tolerance``."""
        recorded = (self.run_info or {}).get("history_stride_s") or {}
        if not self.history or not recorded:
            return None
        if any(abs(spacing_s / s - 1.0) <= tolerance for s in recorded.values() if s > 0):
            return None
        msg = (f"history frames are {spacing_s:g} s apart; the run was trained with "
               f"{recorded} s between history frames: give frames at the trained spacing")
        warnings.warn(msg, UserWarning, stacklevel=2)
        return msg

    def step(
        self,
        current_image: ImageInput,
        goal_image: ImageInput | None = None,
        goal_xy: Sequence[float] | np.ndarray | None = None,
        history: Sequence[ImageInput] = (),
        history_spacing_s: float | None = None,
    ) -> PolicyOutput:
        """One control step: camera frames in, waypoints or a stop signal out.

        Each image is JPEG bytes or a JPEG file path (decoded exactly as training and the
        evaluator decode frames) or a raw HxWx3 uint8 array (``prepare_view``); see inputs.py.
        """
        t0 = self._now()
        notes: list[str] = []
        if history_spacing_s is not None and history:
            spacing_note = self.check_history_spacing(history_spacing_s)
            if spacing_note:
                notes.append(spacing_note)
        modality = modality_of(goal_image is not None, goal_xy is not None)
        current = as_frame("current_image", current_image)
        past = [as_frame(f"history[{k}]", img) for k, img in enumerate(history)]
        check_history(past, current, self.history, self.trained_history)
        xy, clamped = None, False
        if goal_xy is not None:
            xy, clamped = goal_coordinate(goal_xy)
            if clamped:
                msg = (
                    f"goal_xy {np.asarray(goal_xy, float).tolist()} m is outside the value bins' "
                    "range "
                    f"[-{BOUND_M:g}, {BOUND_M:g}] m; clamped to {xy.tolist()}"
                )
                notes.append(msg)
                warnings.warn(msg, UserWarning, stacklevel=2)
        goal_key, goal_view = None, None
        if goal_image is not None:
            goal = as_frame("goal_image", goal_image)
            if self.optimized:
                # The goal's identity: its bytes and how they are prepared (hashing a 1280x720
                # frame takes ~2 ms, far less than its vision-tower pass).
                goal_key = frame_key(goal, self.crop, self.image_size, self.bgr)
                goal_view = self._rt.goal_views.get(goal_key)
            if goal_view is None:
                goal_view = self._view(goal)
                if goal_key is not None:
                    self._remember(self._rt.goal_views, goal_key, goal_view)
        inputs = PromptInputs(
            history_views=[self._view(f) for f in past],
            current_view=self._view(current),
            goal_view=goal_view,
            goal_xy_m=xy,
            modality=modality,
        )
        t_prep = self._now()
        pred, timings, reused = self._predict(inputs, goal_key)
        timings = {
            "prepare_ms": 1000 * (t_prep - t0),
            **timings,
            "total_ms": 1000 * (self._now() - t0),
        }
        wp = pred.waypoints(self.decode)
        return PolicyOutput(
            kind=pred.kind,
            waypoints_m=_as_xy(wp),
            waypoints_snapped_m=_as_xy(pred.snapped_m),
            waypoints_continuous_m=_as_xy(pred.continuous_m),
            raw_tokens=pred.tokens,
            raw_text=self.token_text(pred.tokens),
            modality=modality,
            history=self.history,
            goal_xy_m=xy,
            goal_clamped=clamped,
            goal_features_reused=reused,
            warnings=tuple(notes),
            timings_ms=timings,
        )

    def predict(self, inputs: PromptInputs, goal_key: str | None = None) -> Prediction:
        """Prepared views in, both decodes out (the evaluator's entry; ``step`` uses it too)."""
        return self._predict(inputs, goal_key)[0]

    def token_text(self, ids: Sequence[int]) -> str:
        toks = self.processor.tokenizer.convert_ids_to_tokens([int(i) for i in ids])
        # Ids past the tokenizer's vocabulary (a model vocab padded beyond it) have no string.
        return " ".join(
            t if t is not None else f"<id:{int(i)}>" for t, i in zip(toks, ids, strict=True)
        )

    def clear_goal_cache(self) -> None:
        self._rt.goal_feats.clear()
        self._rt.goal_views.clear()

    def reserve_cache(self, n_tokens: int) -> None:
        """Allocate the static cache for prompts up to ``n_tokens`` (+ the 18 new) up front, so
        that every later prompt decodes into the same buffers and one compiled graph."""
        self._static_cache(int(n_tokens) + self.options.max_new_tokens)

    # --- internals ---------------------------------------------------------------------------
    def _predict(
        self, inputs: PromptInputs, goal_key: str | None
    ) -> tuple[Prediction, dict[str, float], bool]:
        t0 = self._now()
        ex = encode(inputs, self.token_map, self.processor)
        device = self.model.device
        model_in: dict[str, Any] = {
            k: ex[k].unsqueeze(0).to(device)
            for k in ("input_ids", "attention_mask", "mm_token_type_ids")
        }
        pixels = ex["pixel_values"].to(device, self.model.dtype)
        positions = ex["image_position_ids"].to(device)
        t_enc = self._now()
        reused = False
        if not self.optimized:
            model_in.update(pixel_values=pixels, image_position_ids=positions)
            t_vis = t_enc
            ids, logits = generate(self.model, model_in, self.token_map, self.options)
        else:
            feats, reused = self._image_features(inputs, pixels, positions, goal_key)
            t_vis = self._now()
            from transformers.modeling_outputs import BaseModelOutputWithPooling

            # Gemma 4 reads pooler_output as a tuple of per-image tensors (get_image_features).
            mm = {"image": BaseModelOutputWithPooling(pooler_output=feats)}  # type: ignore[arg-type]
            cache = self._static_cache(
                int(model_in["input_ids"].shape[1]) + self.options.max_new_tokens
            )
            ids, logits = generate(
                self.model,
                model_in,
                self.token_map,
                self.options,
                cache=cache,
                mm_encoder_outputs=mm,
            )
        t_gen = self._now()
        pred = parse_generation(ids.tolist(), logits, self.token_map, self._end_ids)
        timings = {
            "encode_ms": 1000 * (t_enc - t0),
            "vision_ms": 1000 * (t_vis - t_enc),
            "generate_ms": 1000 * (t_gen - t_vis),
        }
        return pred, timings, reused

    def _image_features(
        self,
        inputs: PromptInputs,
        pixels: torch.Tensor,
        positions: torch.Tensor,
        goal_key: str | None,
    ) -> tuple[tuple[torch.Tensor, ...], bool]:
        """Per-image projected features, prompt order; the goal view's (last) from the cache."""
        n_fresh = pixels.shape[0] - int(has_goal_image(inputs.modality))
        with torch.no_grad():
            fresh = tuple(
                self.model.get_image_features(pixels[:n_fresh], positions[:n_fresh]).pooler_output
            )
            if not has_goal_image(inputs.modality):
                return fresh, False
            assert inputs.goal_view is not None
            key = goal_key or digest("view", inputs.goal_view)
            goal = self._rt.goal_feats.get(key)
            reused = goal is not None
            if goal is None:
                goal = tuple(
                    self.model.get_image_features(
                        pixels[n_fresh:], positions[n_fresh:]
                    ).pooler_output
                )
                self._remember(self._rt.goal_feats, key, goal)
            else:
                self._rt.goal_feats.move_to_end(key)
        return fresh + goal, reused

    def _static_cache(self, length: int) -> Any:
        """One static cache, grown (never shrunk) to the longest prompt seen, reset per call."""
        from transformers import StaticCache

        rt = self._rt
        if rt.cache is None or length > rt.cache_len:
            rt.cache = StaticCache(
                config=self.model.config.get_text_config(decoder=True), max_cache_len=length
            )
            rt.cache_len = length
        else:
            rt.cache.reset()
        return rt.cache

    @staticmethod
    def _remember(store: OrderedDict[str, Any], key: str, value: Any) -> None:
        store[key] = value
        store.move_to_end(key)
        while len(store) > GOAL_CACHE_SIZE:
            store.popitem(last=False)

    def _view(self, frame: Frame) -> np.ndarray:
        return view(frame, crop=self.crop, size=self.image_size, bgr=self.bgr)

    def _prepare(self, name: str, image: ImageInput) -> np.ndarray:
        """The model view of one image argument, as ``step`` makes it."""
        return self._view(as_frame(name, image))

    def _now(self) -> float:
        if self.model.device.type == "cuda":
            torch.cuda.synchronize(self.model.device)
        return time.perf_counter()
