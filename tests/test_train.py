"""The trainer: loss goes down, run folder contents, exact resume, warm-start checks, bad input."""
# Fixtures are imported from model_fixtures and rebound as test arguments:
# ruff: noqa: F401, F811

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import torch
from model_fixtures import data_dir, tiny_dir, tiny_processor, token_map, write_test_manifest
from peft import PeftModel
from safetensors.torch import load_file

from gemnav_model import config as configmod
from gemnav_model.cli import train_main
from gemnav_model.dataset import ManifestDataset, collate_single, model_inputs
from gemnav_model.errors import GemNavModelError
from gemnav_model.loading import load_model
from gemnav_model.lora import LoraSettings, apply_lora
from gemnav_model.loss import total_loss
from gemnav_model.monitor import WALL_CLOCK_FIELDS
from gemnav_model.schedule import sample_order, shard
from gemnav_model.tiny import make_tiny
from gemnav_model.train import _SimulatedKillError, lr_factor, train

QUIET: Any = lambda msg: None  # noqa: E731


@pytest.fixture(scope="module")
def pose_data(data_dir: Path, tmp_path_factory) -> Path:
    """One image per sample (pose goals, h = 0) keeps each step around a second on this CPU."""
    root = tmp_path_factory.mktemp("pose")
    write_test_manifest(root / "pose.parquet", n_rows=8, modalities=(4,), seed=3)
    return root


def _cfg(
    tiny_dir: Path, data_dir: Path, pose_data: Path, out: Path, **kw: Any
) -> configmod.TrainConfig:
    base = {
        "model": str(tiny_dir),
        "manifests": ["pose.parquet"],
        "manifest_dir": str(pose_data),
        "frames": str(data_dir / "frames"),
        "out": str(out),
        "steps": 4,
        "warmup_steps": 2,
        "lr": 1e-3,
        "num_workers": 0,
        "log_every": 1,
        "save_every": 2,
        "runs_dir": str(out.parent),
    }
    return configmod.resolve(base, kw)


def test_a_few_steps_lower_the_loss_on_a_fixed_batch(
    data_dir: Path,
    pose_data: Path,
    tiny_dir: Path,
    tiny_processor,
    token_map,
) -> None:
    ds = ManifestDataset(pose_data / "pose.parquet", data_dir / "frames", tiny_processor, token_map)
    batch = collate_single([ds[0]])
    torch.manual_seed(0)
    model = apply_lora(load_model(tiny_dir), LoraSettings())
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=5e-3)
    losses = []
    for _ in range(6):
        out = model(**model_inputs(batch, "cpu", torch.float32), logits_to_keep=19)
        parts = total_loss(
            out.logits, batch["labels"], batch["is_trajectory"], batch["waypoints"], token_map
        )
        parts.loss.backward()
        opt.step()
        opt.zero_grad()
        losses.append(float(parts.loss.detach()))
    assert losses[-1] < losses[0] - 0.5, losses


def _adapter(run: Path) -> dict[str, torch.Tensor]:
    return load_file(str(run / "adapter_model.safetensors"))


def _metrics(run: Path) -> list[dict[str, Any]]:
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    for r in rows:
        for k in WALL_CLOCK_FIELDS:  # wall-clock and memory: the only fields allowed to differ
            r.pop(k, None)
    return rows


@pytest.fixture(scope="module")
def straight_run(tiny_dir: Path, data_dir: Path, pose_data: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "straight"
    return train(_cfg(tiny_dir, data_dir, pose_data, out), log=QUIET)


def test_run_folder(straight_run: Path, tiny_dir: Path, pose_data: Path, token_map) -> None:
    info = json.loads((straight_run / "gemnav.json").read_text())
    assert info["token_map"] == token_map.to_json()
    assert info["history"] == 0 and info["crop"] == "stretch" and info["max_soft_tokens"] == 70
    assert info["base_model"]["path"] == str(tiny_dir.resolve()) and len(info["manifests"]) == 1
    assert info["manifests"][0]["fingerprint"] and info["config"]["steps"] == 4
    assert info["lora"]["trainable_params"] == 129_024
    rows = json.loads(
        "[" + ",".join((straight_run / "metrics.jsonl").read_text().splitlines()) + "]"
    )
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    assert set(rows[0]) == {
        "step",
        "loss",
        "loss_ce",
        "loss_aux",
        "lr",
        "grad_norm",
        "grad_norm_max",
        "window_steps",
        "samples_per_s",
        "tokens_per_s",
        "peak_mem_gib",
        "peak_mem_kind",
        "skipped_steps",
        "samples",
    }
    # One process, one sample per step: [manifest index, sample_id] in the seeded order.
    ds_ids = pd.read_parquet(pose_data / "pose.parquet")["sample_id"]
    assert [r["samples"] for r in rows] == [
        [[[0, int(ds_ids[i])]]] for i in sample_order([8], [1.0], 4, seed=0)[:, 1]
    ]
    assert [r["lr"] for r in rows] == pytest.approx(
        [5e-4, 1e-3, 1e-3, 1e-3]
    )  # linear warm-up over 2
    # peft's own loader reads the adapter; weights differ from the fresh init after training.
    peft_model = PeftModel.from_pretrained(load_model(tiny_dir), str(straight_run))
    lora_b = [p for n, p in peft_model.named_parameters() if "lora_B" in n]
    assert lora_b and any(float(p.abs().sum()) > 0 for p in lora_b)


def test_resume_equals_an_uninterrupted_run(
    straight_run: Path,
    tiny_dir: Path,
    data_dir: Path,
    pose_data: Path,
) -> None:
    out = straight_run.parent / "killed"
    cfg = _cfg(tiny_dir, data_dir, pose_data, out)
    with pytest.raises(_SimulatedKillError):
        train(cfg, stop_after=3, log=QUIET)  # checkpoint at step 2, step 3 logged, then "killed"
    assert not (out / "gemnav.json").exists() and (out / "checkpoints" / "step_00000002").is_dir()
    with pytest.raises(GemNavModelError, match="already holds a run"):
        train(cfg, log=QUIET)
    with pytest.raises(GemNavModelError, match="different config than the run's: steps"):
        train(_cfg(tiny_dir, data_dir, pose_data, out, steps=5), resume=True, log=QUIET)
    train(cfg, resume=True, log=QUIET)
    a, b = _adapter(straight_run), _adapter(out)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert _metrics(out) == _metrics(straight_run)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_resume_refuses_changed_inputs(tiny_dir: Path, data_dir: Path, tmp_path: Path) -> None:
    """A manifest or base model that changed since the run started is refused on --resume,
    naming the file and what to do, before anything in the run folder is touched."""
    mdir, model = tmp_path / "m", tmp_path / "model"
    mdir.mkdir()
    write_test_manifest(mdir / "pose.parquet", n_rows=8, modalities=(4,), seed=3)
    shutil.copytree(tiny_dir, model)
    out = tmp_path / "run"
    cfg = _cfg(model, data_dir, mdir, out)
    with pytest.raises(_SimulatedKillError):
        train(cfg, stop_after=2, log=QUIET)  # checkpoint at step 2, then "killed"
    saved = json.loads((out / "config.json").read_text())["inputs"]
    assert saved["manifests"][0]["path"] == str((mdir / "pose.parquet").resolve())
    state = torch.load(out / "checkpoints" / "step_00000002" / "state.pt", weights_only=True)
    assert state["inputs"] == saved
    before = _snapshot(out)

    write_test_manifest(mdir / "pose.parquet", n_rows=8, modalities=(4,), seed=4, overwrite=True)
    with pytest.raises(GemNavModelError) as err:
        train(cfg, resume=True, log=QUIET)
    msg = str(err.value)
    assert f"{(mdir / 'pose.parquet').resolve()}: manifest changed since the run in {out}" in msg
    assert "restore them" in msg and "--overwrite" in msg
    # The checkpoint's own copy guards a run whose config.json lost its fingerprints.
    cfg_bytes = (out / "config.json").read_bytes()
    cfg_json = json.loads(cfg_bytes)
    (out / "config.json").write_text(
        json.dumps({k: v for k, v in cfg_json.items() if k != "inputs"})
    )
    with pytest.raises(
        GemNavModelError, match=r"manifest changed since the run in .*step_00000002"
    ):
        train(cfg, resume=True, log=QUIET)
    (out / "config.json").write_bytes(cfg_bytes)
    assert _snapshot(out) == before  # nothing written by the refused resumes

    # Rebuilt from the same inputs and seed, the manifest is byte-identical: accepted again.
    write_test_manifest(mdir / "pose.parquet", n_rows=8, modalities=(4,), seed=3, overwrite=True)
    make_tiny(model, seed=1, overwrite=True)  # another base model at the same path
    with pytest.raises(GemNavModelError, match=rf"{model.resolve()}: base model changed"):
        train(cfg, resume=True, log=QUIET)
    assert _snapshot(out) == before
    make_tiny(model, seed=0, overwrite=True)
    train(cfg, resume=True, log=QUIET)
    assert (out / "gemnav.json").is_file()


def test_new_run_refuses_a_folder_with_user_files(
    tiny_dir: Path, data_dir: Path, pose_data: Path, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "README.md").write_text("my notes")
    (out / "metrics.jsonl").write_text('{"mine": 1}\n')
    (out / "config.json").write_text('{"model_type": "gemma4"}')  # not a gemnav-train config
    before = _snapshot(out)
    cfg = _cfg(tiny_dir, data_dir, pose_data, out, steps=1)
    with pytest.raises(GemNavModelError) as err:
        train(cfg, log=QUIET)
    msg = str(err.value)
    assert f"--out {out} is not empty and is not a gemnav-train run folder" in msg
    assert "README.md" in msg and "--overwrite" in msg
    with pytest.raises(GemNavModelError, match="nothing to resume"):
        train(cfg, resume=True, log=QUIET)

    def argv(folder: Path) -> list[str]:
        return [
            *("--model", str(tiny_dir), "--manifest", str(pose_data / "pose.parquet")),
            *("--frames", str(data_dir / "frames"), "--out", str(folder), "--steps", "1"),
            *("--num-workers", "0", "--warmup-steps", "0"),
        ]

    assert train_main(argv(out)) == 2
    assert "--overwrite to write into it anyway" in capsys.readouterr().err
    assert _snapshot(out) == before
    assert train_main([*argv(out), "--overwrite"]) == 0
    assert (out / "adapter_model.safetensors").is_file() and (out / "gemnav.json").is_file()
    assert json.loads((out / "config.json").read_text())["steps"] == 1
    # --overwrite of a run removes its adapter: a replacement killed early never looks done.
    with pytest.raises(_SimulatedKillError):
        train(_cfg(tiny_dir, data_dir, pose_data, out, steps=3), overwrite=True, stop_after=1)
    assert not (out / "adapter_model.safetensors").exists() and not (out / "gemnav.json").exists()
    # An empty folder needs no --overwrite.
    (tmp_path / "empty").mkdir()
    assert train_main(argv(tmp_path / "empty")) == 0


def test_torchrun_two_processes_share_the_data(
    tiny_dir: Path, data_dir: Path, pose_data: Path, tmp_path: Path
) -> None:
    """``torchrun --nproc-per-node 2`` (gloo on CPU): one run folder, each rank its own shard."""
    out, bin_dir = tmp_path / "ddp", Path(sys.executable).parent
    cmd = [
        *(str(bin_dir / "torchrun"), "--standalone", "--nproc-per-node", "2"),
        str(bin_dir / "gemnav-train"),
        *("--model", str(tiny_dir), "--manifest", str(pose_data / "pose.parquet")),
        *("--frames", str(data_dir / "frames"), "--out", str(out), "--device", "cpu"),
        *("--steps", "2", "--warmup-steps", "0", "--lr", "1e-3", "--log-every", "1"),
        *("--save-every", "0", "--num-workers", "0"),
    ]
    t0 = time.perf_counter()
    res = subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        check=False,
    )
    assert res.returncode == 0, res.stderr[-4000:]
    assert sorted(p.name for p in out.iterdir()) == [
        "README.md",
        "adapter_config.json",
        "adapter_model.safetensors",
        "config.json",
        "gemnav.json",
        "metrics.jsonl",
    ]
    # Rank 0 alone writes: one save, one parameter report.
    assert res.stderr.count("gemnav-train: wrote adapter") == 1
    assert res.stderr.count("gemnav-train: trainable parameters") == 1
    assert _adapter(out) and json.loads((out / "gemnav.json").read_text())["steps"] == 2
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2]
    # Rank r trains on every 2nd sample of the seeded order from the r-th on (schedule.shard).
    ids = pd.read_parquet(pose_data / "pose.parquet")["sample_id"].to_numpy()
    order = sample_order([len(ids)], [1.0], 2 * 2, seed=0)
    for step, row in enumerate(rows):
        want = [[[0, int(ids[order[2 * step + rank, 1]])]] for rank in range(2)]
        assert row["samples"] == want
    assert rows[0]["samples"][0] != rows[0]["samples"][1]
    print(f"torchrun 2 x 2 steps: {time.perf_counter() - t0:.1f} s")


def test_warm_start_checks_model_and_token_mapping(
    straight_run: Path,
    tiny_dir: Path,
    data_dir: Path,
    pose_data: Path,
    tmp_path: Path,
) -> None:
    warm = tmp_path / "warm"
    cfg = _cfg(
        tiny_dir,
        data_dir,
        pose_data,
        warm,
        init_adapter=straight_run.name,
        steps=1,
        lr=1e-12,
        runs_dir=str(straight_run.parent),
    )
    train(cfg, log=QUIET)
    a, b = _adapter(straight_run), _adapter(warm)
    # lr 1e-12 for one step: the warm run's adapter is the loaded one to within float noise.
    assert all(torch.allclose(a[k], b[k], atol=1e-9) for k in a)
    other_model = make_tiny(tmp_path / "other", seed=1)
    with pytest.raises(GemNavModelError, match=r"trained on base model .* fingerprint"):
        train(
            _cfg(other_model, data_dir, pose_data, tmp_path / "x", init_adapter=str(straight_run)),
            log=QUIET,
        )
    tampered = tmp_path / "tampered"
    shutil.copytree(straight_run, tampered)
    info = json.loads((tampered / "gemnav.json").read_text())
    info["token_map"]["roles"]["eot_traj"]["id"] = 3
    (tampered / "gemnav.json").write_text(json.dumps(info))
    with pytest.raises(GemNavModelError, match="token mapping differs"):
        train(
            _cfg(tiny_dir, data_dir, pose_data, tmp_path / "y", init_adapter=str(tampered)),
            log=QUIET,
        )
    assert (
        not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
    )  # nothing written, no step run


def test_bad_inputs_fail_before_any_step(
    tiny_dir: Path,
    data_dir: Path,
    pose_data: Path,
    tmp_path: Path,
) -> None:
    few = make_tiny(tmp_path / "few", n_unused=40)
    with pytest.raises(GemNavModelError, match="has 40 reserved <unusedN> tokens, GemNav needs 69"):
        train(_cfg(few, data_dir, pose_data, tmp_path / "r1"), log=QUIET)
    not_gemma = tmp_path / "notgemma"
    not_gemma.mkdir()
    (not_gemma / "config.json").write_text('{"model_type": "qwen2"}')
    with pytest.raises(GemNavModelError, match="model_type is 'qwen2'"):
        train(_cfg(not_gemma, data_dir, pose_data, tmp_path / "r2"), log=QUIET)
    frames = tmp_path / "frames"
    shutil.copytree(data_dir / "frames", frames)
    shutil.rmtree(frames / "synth" / "traj01" / "frames")
    with pytest.raises(GemNavModelError, match="frames it needs are missing"):
        train(
            configmod.resolve(
                _cfg(tiny_dir, data_dir, pose_data, tmp_path / "r3").as_dict(),
                {"frames": str(frames)},
            ),
            log=QUIET,
        )
    assert not any((tmp_path / r).exists() for r in ("r1", "r2", "r3"))


def test_recipe_errors_and_flags(tmp_path: Path, capsys) -> None:
    recipe = tmp_path / "bad.toml"
    recipe.write_text('model = "m"\nlearning_rate = 1e-4\nsteps = "ten"\n')
    with pytest.raises(GemNavModelError) as err:
        configmod.resolve(configmod.read_recipe(recipe), {}, source=str(recipe))
    msg = str(err.value)
    assert "unknown keys ['learning_rate']" in msg and "valid keys: model, manifests" in msg
    assert "steps: expected int, got 'ten'" in msg  # every problem at once
    assert train_main(["--recipe", str(recipe)]) == 2
    assert "gemnav-train: error: invalid training config" in capsys.readouterr().err
    good = tmp_path / "good.toml"
    good.write_text(
        'model = "m"\nmanifests = ["a_h{h}.parquet"]\nout = "o"\nsteps = 10\nlr = 2e-4\n'
    )
    cfg = configmod.resolve(configmod.read_recipe(good), {"steps": 3, "history": 2})
    assert cfg.steps == 3 and cfg.lr == 2e-4 and cfg.manifests == ("a_h2.parquet",)
    with pytest.raises(GemNavModelError, match=r"use \{h\}: set history"):
        configmod.resolve(configmod.read_recipe(good), {})


def test_schedule_mix_and_sharding() -> None:
    order = sample_order([5, 7], [1, 3], 4000, seed=0)
    assert np.array_equal(order, sample_order([5, 7], [1, 3], 4000, seed=0))
    share = np.mean(order[:, 0] == 1)
    assert 0.72 < share < 0.78  # 1:3 weighting
    rows0 = order[order[:, 0] == 0, 1]
    assert sorted(rows0[:5].tolist()) == list(range(5))  # every row once per epoch
    assert np.array_equal(sample_order([5, 7], [1, 3], 100, seed=0), order[:100])  # prefix-stable
    world = 3
    shards = [shard(order, r, world) for r in range(world)]
    assert sum(len(s) for s in shards) == len(order)
    for r, s in enumerate(shards):
        assert np.array_equal(s, order[r::world])
    assert np.array_equal(shard(order, 0, 1), order)
    with pytest.raises(GemNavModelError):
        shard(order, 3, 3)
    assert [lr_factor(s, 500) for s in (0, 249, 499, 10_000)] == [1 / 500, 0.5, 1.0, 1.0]


def test_every_shipped_recipe_resolves() -> None:
    root = Path(__file__).resolve().parents[1] / "recipes" / "train"
    recipes = sorted(root.rglob("*.toml"))
    assert {p.parent.name for p in recipes} >= {"chain", "frame", "ablations"}
    for path in recipes:
        cfg = configmod.resolve(
            configmod.read_recipe(path), {"model": "m", "out": "o", "history": 0}, source=str(path)
        )
        assert cfg.lr == 1e-4 and cfg.warmup_steps == 500 and cfg.steps == 40_000
        assert all("{h}" not in m for m in cfg.manifests)
    seed = configmod.read_recipe(root / "chain" / "seed.toml")
    assert seed["manifests"] == ["scand_d_h{h}_m001.parquet"] and "init_adapter" not in seed
    chain = {p: configmod.read_recipe(root / "chain" / f"{p}.toml") for p in ("A", "B", "C1", "C2")}
    assert [chain[p].get("init_adapter") for p in chain] == [None, "seed", "B", "C1"]
    assert [chain[p]["manifests"] for p in chain] == [
        ["scand_d_h{h}_m101.parquet"],
        ["scand_d_h{h}_m101.parquet"],
        ["scand_d_h{h}_m010.parquet"],
        ["scand_d_h{h}_m111.parquet"],
    ]
    # The crop-mode ablation: the chain at crop top and center, all else as chain/.
    for crop in ("top", "center"):
        for phase in ("seed", "A", "B", "C1", "C2"):
            got = configmod.read_recipe(root / f"crop_{crop}" / f"{phase}.toml")
            want = configmod.read_recipe(root / "chain" / f"{phase}.toml")
            assert want["crop"] == "stretch" and got == {**want, "crop": crop}
    assert {p.parent.name for p in recipes} >= {"crop_top", "crop_center"}
    mix = configmod.resolve(
        configmod.read_recipe(root / "ablations" / "mix_scand_tw.toml"), {"model": "m", "out": "o"}
    )
    assert mix.mix_weights == (1.0, 3.0) and mix.history == 2
