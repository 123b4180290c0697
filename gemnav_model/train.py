"""The one linear trainer: a manifest mix in, a LoRA adapter run folder out.

Order of work (every bad input is reported before the first training step):
1. config validated; the model folder, tokenizer (69 reserved tokens) and every manifest's
   frames checked; a warm-start run's base model, token mapping, crop, image size, soft-token
   budget, history depth and LoRA shape checked;
2. model loaded (bf16 + gradient checkpointing on GPU, fp32 on CPU), its value-bin embedding
   rows checked for separation (a warning with the figures), LoRA applied to the language
   tower, the warm-start adapter copied in, trainable parameters printed;
3. AdamW with linear warm-up then ``schedule.lr_factor`` (constant, linear or cosine), batch 1
   per device, ``grad_accum`` micro-batches per step, a fixed step budget; samples in the seeded
   order of ``schedule.sample_order``, rank r of W taking every W-th (DDP via torchrun); a step
   whose loss or gradient norm is not finite is skipped, at most ``max_bad_steps`` times, then
   the run stops naming the step; metrics.jsonl rows and val-loss rows as ``monitor.py`` says;
4. every ``save_every`` steps a checkpoint (checkpoint.py: an evaluable adapter and the
   optimiser, scheduler, RNG and data position, read back with ``weights_only=True``);
   ``--resume`` restarts from the latest one and reproduces the uninterrupted run, and refuses
   a base model or manifest whose fingerprint differs from the one saved when the run started;
   a new run refuses a non-empty --out that is not a gemnav-train run unless --overwrite, and
   any --out that is or lies inside one of its inputs;
5. the adapter in peft's format in RUN_DIR (never one holding a non-finite value), beside
   gemnav.json (see run.py), metrics.jsonl and the model card README.md (card.py).
"""

from __future__ import annotations

import math
import os
import time
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from peft import get_peft_model_state_dict, set_peft_model_state_dict
from torch.utils.data import ConcatDataset, DataLoader

from gemnav_data.framestore import write_json_atomic
from gemnav_data.progress import Progress
from gemnav_model import config as configmod
from gemnav_model import splitcheck
from gemnav_model.card import read_metrics, write_model_card
from gemnav_model.checkpoint import (
    STATE_FILE,
    latest_checkpoint,
    load_state,
    non_finite_tensors,
    save_checkpoint,
    set_rng_state,
    truncate_metrics,
)
from gemnav_model.config import TrainConfig
from gemnav_model.dataset import ManifestDataset, collate_single
from gemnav_model.errors import GemNavModelError
from gemnav_model.loading import (
    load_model,
    load_processor,
    model_fingerprint,
    resolve_device,
    resolve_dtype,
)
from gemnav_model.lora import (
    LoraSettings,
    apply_lora,
    count_trainable,
    expected_trainable_params,
    load_adapter_weights,
    read_adapter_config,
)
from gemnav_model.loss import batch_loss
from gemnav_model.monitor import (
    TENSORBOARD_DIR,
    Sink,
    Window,
    log_to_stderr,
    peak_memory,
    raise_item_error,
    tensorboard_writer,
    val_losses,
    val_sample,
)
from gemnav_model.run import (
    INPUTS_KEY,
    METRICS_FILE,
    RUN_CONFIG_FILE,
    RUN_INFO_FILE,
    RUN_INFO_VERSION,
    check_compatible,
    check_same_inputs,
    file_fingerprint,
    parent_mismatches,
    prepare_run_dir,
    refuse_out_inside_inputs,
    run_inputs,
    write_run_info,
)
from gemnav_model.schedule import lr_factor, sample_order, shard
from gemnav_model.tokens import TokenMap, bin_separation, separation_message


class _SimulatedKillError(Exception):
    """Raised by the test hook ``stop_after`` to simulate a kill after a given step."""


@dataclass(frozen=True)
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed() -> Dist:
    """torchrun sets WORLD_SIZE/RANK/LOCAL_RANK; without them this is a single process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    import torch.distributed as dist

    backend = "nccl" if torch.cuda.is_available() else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if torch.cuda.is_available():
        torch.cuda.set_device(local)
    return Dist(rank=dist.get_rank(), world=dist.get_world_size(), local_rank=local)


def pick_device(cfg: TrainConfig, d: Dist) -> torch.device:
    if cfg.device == "auto":
        return (
            torch.device(f"cuda:{d.local_rank}")
            if torch.cuda.is_available()
            else torch.device("cpu")
        )
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        resolve_device(cfg.device)  # raises, saying how to get a CUDA torch
    return torch.device(f"cuda:{d.local_rank}" if cfg.device == "cuda" else cfg.device)


# --- checks and data (everything before the model is loaded) -----------------------------


@dataclass
class Prepared:
    cfg: TrainConfig
    out: Path
    manifests: list[Path]
    datasets: list[ManifestDataset]
    processor: Any
    token_map: TokenMap
    history: int
    base_fingerprint: str
    init_dir: Path | None
    init_info: dict[str, Any] | None
    inputs: dict[str, Any]  # base model and manifest fingerprints (run.run_inputs)
    val_datasets: list[ManifestDataset]
    parent_mismatch: list[str]


def prepare(
    cfg: TrainConfig,
    resume: bool = False,
    overwrite: bool = False,
    d: Dist | None = None,
    reads: list[tuple[str, str | Path]] | None = None,
) -> Prepared:
    """All checks that need no model weights: folders, tokenizer, manifests, frames, adapter.
    ``reads``: more inputs --out must stay outside of (the recipe file)."""
    d = d or Dist()
    manifests, init_dir = configmod.resolve_paths(cfg)
    missing = [str(m) for m in manifests if not m.is_file()]
    if missing:
        raise GemNavModelError(
            f"manifests not found: {missing} (manifest_dir {cfg.manifest_dir!r})"
        )
    refuse_out_inside_inputs(
        cfg.out,
        [
            *(reads or []),
            *(("manifest", m) for m in manifests),
            *(("frame store", f) for f in cfg.frames),
            ("model folder", cfg.model),
            *([("warm-start run folder", init_dir)] if init_dir is not None else []),
        ],
    )
    if cfg.tensorboard:
        tensorboard_writer()  # the optional package is there before any work starts
    processor = load_processor(cfg.model, max_soft_tokens=cfg.max_soft_tokens or None)
    token_map = TokenMap.from_tokenizer(processor.tokenizer, source=f"{cfg.model} tokenizer")
    history = None if cfg.history < 0 else cfg.history
    datasets = [
        ManifestDataset(
            m,
            cfg.frames,
            processor,
            token_map,
            crop=cfg.crop,
            image_size=cfg.image_size,
            split=cfg.split,
            history=history,
        )
        for m in manifests
    ]
    depths = sorted({ds.history for ds in datasets})
    if len(depths) != 1:
        raise GemNavModelError(
            f"manifests mix history depths {depths}: {[str(m) for m in manifests]}"
        )
    val_datasets = []
    if cfg.val_every:
        for m in manifests:
            try:
                val_datasets.append(
                    ManifestDataset(
                        m,
                        cfg.frames,
                        processor,
                        token_map,
                        crop=cfg.crop,
                        image_size=cfg.image_size,
                        split="val",
                        history=depths[0],
                    )
                )
            except GemNavModelError as exc:
                if "no rows with split" not in str(exc):
                    raise
        if not val_datasets:
            raise GemNavModelError(
                f"val_every {cfg.val_every}: no manifest has val rows "
                f"({[str(m) for m in manifests]}); set --val-every 0 or use manifests with a "
                "val split"
            )
    base_fp = model_fingerprint(cfg.model)
    init_info = None
    mismatch: list[str] = []
    if init_dir is not None:
        if not init_dir.is_dir():
            raise GemNavModelError(
                f"init_adapter {cfg.init_adapter!r}: run folder {init_dir} not found"
            )
        init_info = check_compatible(init_dir, base_fp, None)
        now = {
            "crop": cfg.crop,
            "image_size": cfg.image_size,
            "max_soft_tokens": int(processor.image_processor.max_soft_tokens),
            "history": depths[0],
        }
        mismatch = parent_mismatches(init_info, init_dir, token_map, now)
        if mismatch and not cfg.allow_parent_mismatch:
            raise GemNavModelError(
                f"init_adapter {init_dir}: the parent was trained with other inputs than this "
                f"phase ({'; '.join(mismatch)}); use a matching parent, or pass "
                "--allow-parent-mismatch to warm-start anyway (recorded in gemnav.json)"
            )
        read_adapter_config(init_dir)
    splitcheck.check_manifests(manifests, init_info, init_dir)
    inputs = run_inputs(cfg.model, base_fp, manifests)
    out = prepare_run_dir(cfg, inputs, resume, overwrite, main=d.main)
    return Prepared(
        cfg,
        out,
        manifests,
        datasets,
        processor,
        token_map,
        depths[0],
        base_fp,
        init_dir,
        init_info,
        inputs,
        val_datasets,
        mismatch,
    )


# --- the loop ------------------------------------------------------------------------------


def train(
    cfg: TrainConfig,
    *,
    resume: bool = False,
    overwrite: bool = False,
    stop_after: int | None = None,
    log: Any = None,
    reads: list[tuple[str, str | Path]] | None = None,
) -> Path:
    """Run one phase; returns RUN_DIR. ``stop_after`` (tests) aborts after that step."""
    log = log or log_to_stderr
    d = init_distributed()
    prep = prepare(cfg, resume=resume, overwrite=overwrite, d=d, reads=reads)
    if d.world > 1:
        import torch.distributed as dist

        dist.barrier()  # every rank has checked the run folder before rank 0 writes into it
    out = prep.out
    if d.main and not resume:
        write_json_atomic({**cfg.as_dict(), INPUTS_KEY: prep.inputs}, out / RUN_CONFIG_FILE)
    device = pick_device(cfg, d)
    dtype = resolve_dtype(device, cfg.dtype)

    model = load_model(cfg.model, device=device, dtype=dtype)
    embeddings: Any = model.get_input_embeddings().weight
    separation = bin_separation(embeddings[list(prep.token_map.bin_ids)].detach().float().cpu())
    if d.main:
        log(separation_message(separation))
    use_ckpt = cfg.grad_checkpointing == "on" or (
        cfg.grad_checkpointing == "auto" and device.type == "cuda"
    )
    if use_ckpt:
        model.activation_checkpointing_enable(
            activation_checkpointing_kwargs={"use_reentrant": False}
        )
    settings = LoraSettings(rank=cfg.lora_rank, alpha=cfg.lora_alpha, dropout=cfg.lora_dropout)
    torch.manual_seed(cfg.seed)  # LoRA A matrices are drawn here
    peft_model = apply_lora(model, settings)
    if prep.init_dir is not None:
        load_adapter_weights(peft_model, prep.init_dir, settings)
    n_train = count_trainable(peft_model)
    n_expected = expected_trainable_params(model.config.get_text_config(), cfg.lora_rank)
    if d.main:
        log(
            f"gemnav-train: trainable parameters {n_train:,} (LoRA r={cfg.lora_rank} on the "
            f"language tower; expected from the config {n_expected:,}); device {device}, {dtype}, "
            f"gradient checkpointing {'on' if use_ckpt else 'off'}"
        )
    if n_train != n_expected:
        raise GemNavModelError(
            f"trainable parameters {n_train} differ from the config's {n_expected}"
        )
    info = run_info(prep, n_train, separation)
    params = [p for p in peft_model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: lr_factor(s, cfg.warmup_steps, cfg.steps, cfg.schedule)
    )

    start_step = 0
    metrics_path = out / METRICS_FILE
    if resume:
        ckpt = latest_checkpoint(out)
        if ckpt is not None:
            state = load_state(ckpt / STATE_FILE, device)
            if state.get("inputs"):
                check_same_inputs(state["inputs"], prep.inputs, ckpt)
            set_peft_model_state_dict(peft_model, state["adapter"])
            opt.load_state_dict(state["optimizer"])
            sched.load_state_dict(state["scheduler"])
            set_rng_state(state["rng"])
            saved_world = int(state.get("world_size", 1))
            if saved_world != d.world:
                raise GemNavModelError(
                    f"{ckpt}: saved by {saved_world} processes, resumed with {d.world}; the data "
                    "order is split per process, so resume with the same number of processes"
                )
            start_step = int(state["step"])
            log(f"gemnav-train: resuming {out} at step {start_step} (checkpoint {ckpt.name})")
        else:
            log(f"gemnav-train: {out} has no checkpoint yet; starting from step 0")
        if d.main:
            truncate_metrics(metrics_path, start_step)
    elif d.main:
        metrics_path.write_text("")
    sink = (
        Sink(
            metrics_path,
            out / TENSORBOARD_DIR if cfg.tensorboard else None,
            start_step + 1 if resume else None,
        )
        if d.main
        else None
    )

    concat: ConcatDataset[dict[str, torch.Tensor]] = ConcatDataset(prep.datasets)
    offsets = np.cumsum([0] + [len(ds) for ds in prep.datasets])[:-1]
    per_rank = cfg.steps * cfg.grad_accum
    order = sample_order(
        [len(ds) for ds in prep.datasets], configmod.weights(cfg), per_rank * d.world, cfg.seed
    )
    mine = shard(order, d.rank, d.world)
    flat = (offsets[mine[:, 0]] + mine[:, 1]).tolist()
    loader = DataLoader(
        concat,
        batch_size=1,
        sampler=flat[start_step * cfg.grad_accum :],
        num_workers=cfg.num_workers,
        collate_fn=collate_single,
        persistent_workers=False,
        prefetch_factor=2 if cfg.num_workers else None,
    )
    val_picks = val_sample([len(v) for v in prep.val_datasets], cfg.val_samples, cfg.seed)
    train_model: Any = peft_model
    if d.world > 1:
        train_model = torch.nn.parallel.DistributedDataParallel(
            peft_model, device_ids=[d.local_rank] if device.type == "cuda" else None
        )
    train_model.train()

    batches = iter(loader)
    bar = Progress(
        cfg.steps, cfg.name or out.name, "step", initial=start_step, quiet=not d.main
    )  # a bar on a terminal, a line every 30 s in a log
    t_log = time.perf_counter()
    window = Window()
    skipped = 0
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    seen: list[list[int]] = []  # [manifest index, sample_id] of each sample since the last log
    for step in range(start_step, cfg.steps):
        lr_now = float(sched.get_last_lr()[0])
        sums = torch.zeros(4, dtype=torch.float64)  # loss, ce, aux, tokens
        for micro in range(cfg.grad_accum):
            batch = next(batches)
            raise_item_error(batch)
            k = step * cfg.grad_accum + micro  # this process's k-th sample (``mine[k]``)
            seen.append([int(mine[k, 0]), int(batch["sample_id"])])
            sync = micro == cfg.grad_accum - 1 or d.world == 1
            ctx = train_model.no_sync() if not sync else nullcontext()
            with ctx:
                parts = batch_loss(train_model, batch, device, dtype, prep.token_map,
                                   cfg.lambda_aux, cfg.loss_weighting)
                (parts.loss / cfg.grad_accum).backward()
            sums += torch.tensor(
                [
                    float(parts.loss.detach()),
                    float(parts.ce.detach()),
                    float(parts.aux.detach()),
                    float(batch["attention_mask"].sum()),
                ],
                dtype=torch.float64,
            )
        # The norm before clipping (clipping at inf measures it without changing anything).
        grad_norm = float(torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm or float("inf")))
        means = _mean_over_ranks(sums / cfg.grad_accum, d)
        done = step + 1
        if not (math.isfinite(means[0]) and math.isfinite(grad_norm)):
            skipped += 1
            opt.zero_grad(set_to_none=True)
            sched.step()
            what = f"loss {means[0]} (CE {means[1]}, aux {means[2]}), gradient norm {grad_norm}"
            if skipped > cfg.max_bad_steps:
                bar.close()
                raise GemNavModelError(
                    f"{out}: step {done}: {what} is not finite; the run stops without writing "
                    f"an adapter ({skipped} non-finite steps, --max-bad-steps "
                    f"{cfg.max_bad_steps}). Lower --lr, raise --warmup-steps or set "
                    "--max-grad-norm; --resume continues from the last checkpoint"
                )
            if d.main:
                log(
                    f"gemnav-train: step {done}: {what}; step skipped "
                    f"({skipped}/{cfg.max_bad_steps})"
                )
        else:
            opt.step()
            sched.step()
            opt.zero_grad(set_to_none=True)
        window.add_step(means, cfg.grad_accum, grad_norm)
        window.samples += cfg.grad_accum * d.world
        window.tokens += round(means[3] * cfg.grad_accum * d.world)
        bar.update(1, postfix=f"loss {means[0]:.4f}")
        if done % cfg.log_every == 0 or done == cfg.steps:
            rank_samples = _gather_over_ranks(seen, d)  # every rank takes part
            seen = []
            now = time.perf_counter()
            if sink is not None:
                mem, mem_kind = peak_memory(device)
                row = window.row(done, lr_now, now - t_log)
                row.update(peak_mem_gib=mem, peak_mem_kind=mem_kind, skipped_steps=skipped)
                # per process: the [manifest index, sample_id] it trained on since the last
                # line, so each rank's share of the data can be read back
                row["samples"] = rank_samples
                sink.write(row)
            window.reset()
            t_log = now
        if cfg.val_every and done % cfg.val_every == 0:
            if sink is not None:
                vals = val_losses(
                    peft_model,
                    prep.val_datasets,
                    val_picks,
                    device,
                    dtype,
                    prep.token_map,
                    cfg.lambda_aux,
                    cfg.loss_weighting,
                )
                sink.write({"step": done, **vals, "val_samples": len(val_picks)})
            t_log = time.perf_counter()  # validation time is not training throughput
        if cfg.save_every and done % cfg.save_every == 0 and done < cfg.steps and d.main:
            save_checkpoint(
                out,
                done,
                peft_model,
                opt,
                sched,
                done * cfg.grad_accum,
                d.world,
                prep.inputs,
                run_info=info,
                keep=cfg.keep_checkpoints,
            )
        if stop_after is not None and done >= stop_after:
            bar.close()
            raise _SimulatedKillError(f"stopped after step {done}")
    bar.close()
    if sink is not None:
        sink.close()
    if d.main:
        adapter = get_peft_model_state_dict(peft_model)
        bad = non_finite_tensors(adapter)
        if bad:
            raise GemNavModelError(
                f"{out}: after step {cfg.steps} the adapter holds non-finite values ({len(bad)} "
                f"tensors, first {bad[0]}); no adapter written. Lower --lr or raise "
                "--warmup-steps"
            )
        peft_model.save_pretrained(str(out))
        write_run_info(out, info)
        write_model_card(out, {"version": RUN_INFO_VERSION, **info}, read_metrics(metrics_path))
        log(f"gemnav-train: wrote adapter, {RUN_INFO_FILE} and README.md (model card) to {out}")
    if d.world > 1:
        import torch.distributed as dist

        dist.barrier()
        dist.destroy_process_group()
    return out


def _gather_over_ranks(items: list[list[int]], d: Dist) -> list[list[list[int]]]:
    if d.world == 1:
        return [items]
    import torch.distributed as dist

    out: list[Any] = [None] * d.world
    dist.all_gather_object(out, items)
    return out


def _mean_over_ranks(values: torch.Tensor, d: Dist) -> list[float]:
    if d.world > 1:
        import torch.distributed as dist

        t = values.clone().to(
            torch.device(f"cuda:{d.local_rank}") if torch.cuda.is_available() else "cpu"
        )
        dist.all_reduce(t)
        values = t.cpu() / d.world
    return [float(v) for v in values]


def run_info(
    prep: Prepared, n_trainable: int, separation: dict[str, Any] | None = None
) -> dict[str, Any]:
    cfg = prep.cfg
    parent = prep.init_info or {}
    phase = {
        "name": cfg.name or prep.out.name,
        "steps": cfg.steps,
        "manifests": [m.name for m in prep.manifests],
        "init_adapter": parent.get("name"),
        "schedule": cfg.schedule,
    }
    return {
        "name": cfg.name or prep.out.name,
        "config": cfg.as_dict(),
        "token_map": prep.token_map.to_json(),
        "crop": cfg.crop,
        "image_size": cfg.image_size,
        "max_soft_tokens": int(prep.processor.image_processor.max_soft_tokens),
        "history": prep.history,
        "base_model": {
            "path": str(Path(cfg.model).resolve()),
            "fingerprint": prep.base_fingerprint,
        },
        "manifests": [
            {
                "path": str(m.resolve()),
                "fingerprint": file_fingerprint(m),
                "weight": w,
                "rows": len(ds),
                "split": cfg.split,
            }
            for m, ds, w in zip(prep.manifests, prep.datasets, configmod.weights(cfg), strict=True)
        ],
        "init_adapter": None
        if prep.init_dir is None
        else {
            "path": str(prep.init_dir.resolve()),
            "name": parent.get("name"),
            "mismatch_allowed": prep.parent_mismatch,
        },
        "phases": [*parent.get("phases", []), phase],
        "schedule": cfg.schedule,
        "loss_weighting": cfg.loss_weighting,
        "bin_embeddings": separation,
        "lora": {
            "rank": cfg.lora_rank,
            "alpha": cfg.lora_alpha,
            "dropout": cfg.lora_dropout,
            "trainable_params": n_trainable,
        },
        "steps": cfg.steps,
        **splitcheck.run_record(prep.manifests),
    }
