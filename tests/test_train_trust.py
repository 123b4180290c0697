"""Training a researcher can trust, and training settings and files a hostile user hands in.

Window means, validation loss, evaluable checkpoints, schedules, loss weighting, warm-start
parent checks, the bin-embedding check, the model card; non-finite settings and losses, a
crafted checkpoint pickle, --out inside an input, an empty JPEG frame."""
# Fixtures are imported from model_fixtures and rebound as test arguments:
# ruff: noqa: F401, F811

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
import torch
from model_fixtures import data_dir, manifest_table, tiny_dir, tiny_processor, token_map
from safetensors.torch import load_file

from gemnav_data.manifest import write_manifest
from gemnav_model import config as configmod
from gemnav_model import loss as lossmod
from gemnav_model import train as trainmod
from gemnav_model.cli import train_main
from gemnav_model.errors import GemNavModelError
from gemnav_model.loss import ce_loss
from gemnav_model.monitor import val_sample
from gemnav_model.schedule import lr_factor
from gemnav_model.tokens import bin_separation, separation_message
from gemnav_model.train import _SimulatedKillError, train

QUIET: Any = lambda msg: None  # noqa: E731


@pytest.fixture(scope="module")
def mdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """pose.parquet: 8 pose-goal rows, 6 train and 2 val (one image per sample: fast steps)."""
    root = tmp_path_factory.mktemp("trust")
    table = manifest_table(8, 0, seed=3, modalities=(4,))
    split = ["val" if i in (2, 5) else "train" for i in range(8)]
    table = table.set_column(table.schema.get_field_index("split"), "split", pa.array(split))
    write_manifest(table, {"build": {"seed": 3, "history": 0}}, root / "pose.parquet")
    return root


def _cfg(tiny_dir: Path, data_dir: Path, mdir: Path, out: Path, **kw: Any) -> Any:
    base = {
        "model": str(tiny_dir),
        "manifests": ["pose.parquet"],
        "manifest_dir": str(mdir),
        "frames": str(data_dir / "frames"),
        "out": str(out),
        "steps": 4,
        "warmup_steps": 1,
        "lr": 1e-3,
        "num_workers": 0,
        "log_every": 1,
        "save_every": 0,
        "runs_dir": str(out.parent),
    }
    return configmod.resolve({**base, **kw}, {})


def _rows(run: Path) -> list[dict[str, Any]]:
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]


# --- settings ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("lr", math.inf, "lr: must be a finite number"),
        ("lambda_aux", math.nan, "lambda_aux: must be a finite number"),
        ("max_grad_norm", -math.inf, "max_grad_norm: must be a finite number"),
        ("mix_weights", [1.0, math.nan], "mix_weights: every value must be finite"),
        ("tensorboard", "no", "tensorboard: expected true or false"),
        ("allow_parent_mismatch", 1, "allow_parent_mismatch: expected true or false"),
        ("steps", "many", "steps: expected int"),
        ("lr", "fast", "lr: expected float"),
        ("history", 1_000_000, "history: 1000000 is beyond the plausible maximum 64"),
        ("lr", 5.0, "lr: 5.0 is beyond the plausible maximum 1.0"),
        ("lora_rank", 100_000, "lora_rank: 100000 is beyond"),
        ("lora_dropout", 1.0, "lora_dropout: must be < 1"),
        ("schedule", "exponential", "schedule: one of constant | linear | cosine"),
        ("loss_weighting", "sample", "loss_weighting: one of token | row"),
        ("keep_checkpoints", 0, "keep_checkpoints: must be >= 1"),
    ],
)
def test_recipe_values_are_checked(key: str, value: Any, message: str) -> None:
    recipe = {"model": "m", "manifests": ["a.parquet", "b.parquet"], "out": "o", key: value}
    with pytest.raises(GemNavModelError) as err:
        configmod.resolve(recipe, {}, source="phase.toml")
    assert message in str(err.value)


def test_flags_are_checked_and_every_problem_reported(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--model", "m", "--manifest", "a", "--out", "o", "--lr", "inf", "--lambda-aux", "nan"]
    assert train_main(argv) == 2
    err = capsys.readouterr().err
    assert "flag --lr: must be a finite number, got inf" in err
    assert "flag --lambda_aux: must be a finite number, got nan" in err
    assert "Traceback" not in err
    # A boolean is a switch: "--tensorboard no" is a usage error, not "true".
    with pytest.raises(SystemExit):
        train_main([*argv[:6], "--tensorboard", "no"])
    assert "unrecognized arguments: no" in capsys.readouterr().err


# --- pure pieces -----------------------------------------------------------------------------


def test_lr_schedules_by_hand() -> None:
    assert [lr_factor(s, 2, 10, "constant") for s in (0, 1, 2, 9)] == [0.5, 1.0, 1.0, 1.0]
    # linear: 1 at the end of warm-up (step 2), 0 at step 10
    assert [lr_factor(s, 2, 10, "linear") for s in (0, 2, 6, 10)] == [0.5, 1.0, 0.5, 0.0]
    assert lr_factor(6, 2, 10, "cosine") == pytest.approx(0.5)
    assert lr_factor(4, 2, 10, "cosine") == pytest.approx((1 + math.cos(math.pi / 4)) / 2)


def test_loss_weighting_token_and_row_recomputed() -> None:
    """row = sum of token CEs / 18 per row; token = their mean. Recomputed with log_softmax."""
    torch.manual_seed(0)
    vocab, length = 11, 24
    logits = torch.randn(1, length, vocab)
    for n_target in (3, 18):
        labels = torch.full((1, length), -100)
        labels[0, -n_target:] = torch.randint(0, vocab, (n_target,))
        logp = torch.log_softmax(logits[0, :-1], dim=-1)
        tgt = labels[0, 1:]
        per_token = torch.stack([-logp[j, tgt[j]] for j in range(length - 1) if tgt[j] >= 0])
        assert float(ce_loss(logits, labels, "token")) == pytest.approx(float(per_token.mean()))
        assert float(ce_loss(logits, labels, "row")) == pytest.approx(float(per_token.sum() / 18))
    # A stop row's tokens weigh 6x a trajectory row's under token, the same under row.
    with pytest.raises(GemNavModelError, match="loss weighting"):
        ce_loss(logits, labels, "sample")


def test_bin_separation_warns_on_identical_rows() -> None:
    rng = np.random.default_rng(0)
    ok = bin_separation(rng.normal(size=(64, 32)))
    assert ok["distinct"] and "distinguishable" in separation_message(ok)
    rows = np.tile(rng.normal(size=(1, 32)), (64, 1))
    rows[7] += 1e-6
    bad = bin_separation(rows)
    assert not bad["distinct"] and bad["min_pairwise_distance"] < 1e-5
    msg = separation_message(bad)
    assert "WARNING: value-bin token embeddings are near-identical" in msg
    assert "max cosine 1.0000" in msg


# --- a watched run: window means, val loss, checkpoints, schedule, card ---------------------


@pytest.fixture(scope="module")
def watched(tiny_dir: Path, data_dir: Path, mdir: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "watched"
    tb = {"tensorboard": True} if _has_tensorboard() else {}
    cfg = _cfg(
        tiny_dir,
        data_dir,
        mdir,
        out,
        log_every=2,
        save_every=1,
        keep_checkpoints=3,
        val_every=2,
        val_samples=2,
        schedule="cosine",
        warmup_steps=1,
        **tb,
    )
    return train(cfg, log=QUIET)


def _has_tensorboard() -> bool:
    try:
        import tensorboard
    except ImportError:
        return False
    return True


def test_window_means_equal_the_per_step_losses(
    watched: Path, tiny_dir: Path, data_dir: Path, mdir: Path, tmp_path: Path
) -> None:
    """The same run logged every step: each 2-step row of the watched run is the mean of the
    two 1-step rows (same seed, same data, same weights: CPU is deterministic)."""
    every = train(_cfg(tiny_dir, data_dir, mdir, tmp_path / "every", schedule="cosine"), log=QUIET)
    one = [r for r in _rows(every) if "loss" in r]
    two = [r for r in _rows(watched) if "loss" in r]
    assert [r["step"] for r in two] == [2, 4]
    for r, (a, b) in zip(two, [one[0:2], one[2:4]], strict=True):
        for k in ("loss", "loss_ce", "loss_aux", "grad_norm"):
            assert r[k] == pytest.approx((a[k] + b[k]) / 2, rel=1e-6)
        assert r["grad_norm_max"] == pytest.approx(max(a["grad_norm"], b["grad_norm"]))
        assert r["lr"] == b["lr"] and r["window_steps"] == 2
        assert r["samples"] == [a["samples"][0] + b["samples"][0]]
        assert r["tokens_per_s"] > 0 and r["samples_per_s"] > 0 and r["peak_mem_gib"] > 0
    # cosine after one warm-up step: 1e-3 * (1 + cos(pi * (s - 1) / 3)) / 2 at step s
    assert [r["lr"] for r in one] == pytest.approx(
        [1e-3 * lr_factor(s, 1, 4, "cosine") for s in range(4)]
    )


def test_val_loss_rows_recomputed_from_the_checkpoint(
    watched: Path, tiny_dir: Path, data_dir: Path, mdir: Path, tiny_processor, token_map
) -> None:
    """The val_loss of step 2, recomputed from the step-2 checkpoint's adapter on the seeded val
    sample with peft's own loader and the loss functions called directly."""
    from peft import PeftModel

    from gemnav_model.dataset import ManifestDataset, collate_single, model_inputs
    from gemnav_model.loading import load_model
    from gemnav_model.loss import total_loss

    val = [r for r in _rows(watched) if "val_loss" in r]
    assert [r["step"] for r in val] == [2, 4] and all(r["val_samples"] == 2 for r in val)
    ds = ManifestDataset(
        mdir / "pose.parquet", data_dir / "frames", tiny_processor, token_map, split="val"
    )
    picks = val_sample([len(ds)], 2, seed=0)
    model = PeftModel.from_pretrained(
        load_model(tiny_dir), str(watched / "checkpoints" / "step_00000002")
    )
    model.eval()
    losses = []
    with torch.no_grad():
        for _, r in picks:
            b = collate_single([ds[r]])
            n = int((b["labels"] != -100).sum())
            o = model(**model_inputs(b, "cpu", torch.float32), logits_to_keep=n + 1)
            parts = total_loss(
                o.logits, b["labels"], b["is_trajectory"], b["waypoints"], token_map, 0.1
            )
            losses.append([float(parts.loss), float(parts.ce), float(parts.aux)])
    want = np.mean(losses, axis=0)
    assert [val[0]["val_loss"], val[0]["val_loss_ce"], val[0]["val_loss_aux"]] == pytest.approx(
        want.tolist(), rel=1e-5
    )


def test_every_kept_checkpoint_is_an_evaluable_adapter(
    watched: Path, data_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gemnav_model.evaluate import main as eval_main

    ckpts = sorted(p.name for p in (watched / "checkpoints").iterdir())
    assert ckpts == ["step_00000001", "step_00000002", "step_00000003"]  # keep 3; 4 is final
    for name in ckpts:
        c = watched / "checkpoints" / name
        info = json.loads((c / "gemnav.json").read_text())
        assert info["steps"] == int(name[5:]) and info["checkpoint_step"] == int(name[5:])
        state = torch.load(c / "state.pt", weights_only=True)
        adapter = load_file(str(c / "adapter_model.safetensors"))
        saved = {k.replace(".default", ""): v for k, v in state["adapter"].items()}
        assert adapter.keys() == saved.keys()
        assert all(torch.equal(adapter[k], saved[k]) for k in adapter)
    argv = [
        *("--adapter", str(watched / "checkpoints" / "step_00000002")),
        *("--manifest", str(data_dir / "manifests" / "m_h0.parquet")),
        *("--frames", str(data_dir / "frames"), "--out", str(tmp_path / "ev"), "--limit", "1"),
        "--quiet",
    ]
    assert eval_main(argv) == 0
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert m["sets"]["in_distribution"]["n_rows"] == 1


def test_model_card_and_recorded_settings(watched: Path, tiny_dir: Path, mdir: Path) -> None:
    info = json.loads((watched / "gemnav.json").read_text())
    assert info["schedule"] == "cosine" and info["loss_weighting"] == "token"
    assert info["bin_embeddings"]["distinct"] is True
    assert [p["name"] for p in info["phases"]] == ["watched"]
    card = (watched / "README.md").read_text()
    assert card.startswith("---\n") and "library_name: peft" in card
    assert info["base_model"]["fingerprint"] in card
    assert info["manifests"][0]["fingerprint"] in card
    assert "| watched | 4 | pose.parquet | - | cosine |" in card
    last = [r for r in _rows(watched) if "loss" in r][-1]
    assert f"step 4: loss {last['loss']:.4f}" in card
    assert "val loss" in card


def test_tensorboard_events_mirror_metrics(watched: Path) -> None:
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(watched / "tensorboard"))
    acc.Reload()
    loss = [(e.step, e.value) for e in acc.Scalars("train/loss")]
    rows = [r for r in _rows(watched) if "loss" in r]
    assert [s for s, _ in loss] == [r["step"] for r in rows]
    assert [v for _, v in loss] == pytest.approx([r["loss"] for r in rows], rel=1e-6)
    assert [e.step for e in acc.Scalars("val_loss")] == [2, 4]


# --- warm start ----------------------------------------------------------------------------


def test_warm_start_refuses_a_mismatched_parent(
    watched: Path, tiny_dir: Path, data_dir: Path, mdir: Path, tmp_path: Path
) -> None:
    kw = {"init_adapter": str(watched), "steps": 1, "crop": "top", "image_size": 112}
    with pytest.raises(GemNavModelError) as err:
        train(_cfg(tiny_dir, data_dir, mdir, tmp_path / "child", **kw), log=QUIET)
    msg = str(err.value)
    assert "crop: parent 'stretch', this phase 'top'" in msg
    assert "image_size: parent 224, this phase 112" in msg
    assert "--allow-parent-mismatch" in msg and not (tmp_path / "child").exists()
    run = train(
        _cfg(tiny_dir, data_dir, mdir, tmp_path / "child", allow_parent_mismatch=True, **kw),
        log=QUIET,
    )
    info = json.loads((run / "gemnav.json").read_text())
    assert len(info["init_adapter"]["mismatch_allowed"]) == 2
    assert [p["name"] for p in info["phases"]] == ["watched", "child"]


# --- hostile input -------------------------------------------------------------------------


def test_crafted_state_pickle_is_refused_not_run(
    tiny_dir: Path, data_dir: Path, mdir: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    cfg = _cfg(tiny_dir, data_dir, mdir, out, steps=2, save_every=1)
    with pytest.raises(_SimulatedKillError):
        train(cfg, stop_after=1, log=QUIET)
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self) -> tuple[Any, ...]:
            return (Path.touch, (marker,))

    state = out / "checkpoints" / "step_00000001" / "state.pt"
    torch.save({"step": Evil(), "adapter": {}}, state)
    with pytest.raises(GemNavModelError) as err:
        train(cfg, resume=True, log=QUIET)
    assert f"{state}: refused" in str(err.value) and "nothing in it was run" in str(err.value)
    assert not marker.exists()


def test_non_finite_loss_stops_the_run_naming_the_step(
    tiny_dir: Path, data_dir: Path, mdir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = lossmod.total_loss  # the training step scores through loss.batch_loss
    calls = {"n": 0}

    def nan_at_second(*args: Any, **kw: Any) -> Any:
        calls["n"] += 1
        parts = real(*args, **kw)
        if calls["n"] == 2:
            return type(parts)(loss=parts.loss * math.nan, ce=parts.ce, aux=parts.aux)
        return parts

    monkeypatch.setattr(lossmod, "total_loss", nan_at_second)
    out = tmp_path / "nan"
    with pytest.raises(GemNavModelError) as err:
        train(_cfg(tiny_dir, data_dir, mdir, out, steps=3), log=QUIET)
    assert "step 2: loss nan" in str(err.value) and "not finite" in str(err.value)
    assert not (out / "adapter_model.safetensors").exists() and not (out / "gemnav.json").exists()
    # One bad step allowed: skipped, counted, and the adapter written is finite.
    calls["n"] = 0
    run = train(
        _cfg(tiny_dir, data_dir, mdir, tmp_path / "skip", steps=3, max_bad_steps=1), log=QUIET
    )
    assert [r["skipped_steps"] for r in _rows(run)] == [0, 1, 1]
    assert all(
        torch.isfinite(v).all() for v in load_file(str(run / "adapter_model.safetensors")).values()
    )


def test_out_inside_an_input_is_refused(
    tiny_dir: Path, data_dir: Path, mdir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for out, what in (
        (mdir / "pose.parquet", "is the manifest"),
        (data_dir / "frames" / "synth" / "run", "lies inside the frame store"),
        (tiny_dir, "is the model folder"),
    ):
        with pytest.raises(GemNavModelError, match=what):
            train(_cfg(tiny_dir, data_dir, mdir, out), overwrite=True, log=QUIET)
    recipe = tmp_path / "phase.toml"
    recipe.write_text("steps = 1\n")
    argv = [
        "--recipe",
        str(recipe),
        "--model",
        str(tiny_dir),
        "--manifest",
        str(mdir / "pose.parquet"),
    ]
    assert (
        train_main(
            [*argv, "--frames", str(data_dir / "frames"), "--out", str(recipe), "--overwrite"]
        )
        == 2
    )
    assert "is the recipe" in capsys.readouterr().err
    assert recipe.read_text() == "steps = 1\n" and (mdir / "pose.parquet").is_file()


def test_an_empty_jpeg_frame_is_one_line(
    tiny_dir: Path, data_dir: Path, mdir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """SOI+EOI only, read in a DataLoader worker: one line naming the frame, no traceback."""
    frames = tmp_path / "frames"
    shutil.copytree(data_dir / "frames", frames)
    for f in (frames / "synth").glob("traj*/frames/*.jpg"):
        f.write_bytes(b"\xff\xd8\xff\xd9")
    argv = [
        *("--model", str(tiny_dir), "--manifest", str(mdir / "pose.parquet")),
        *("--frames", str(frames), "--out", str(tmp_path / "run"), "--steps", "1"),
        *("--num-workers", "1", "--warmup-steps", "0"),
    ]
    assert train_main(argv) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if "error" in ln]
    assert len(err) == 1 and "Traceback" not in err[0] and "worker" not in err[0]
    assert str(frames / "synth") in err[0] and ".jpg" in err[0]


# --- gemnav-eval: damaged manifests, an adapter that decodes nothing --------------------------


def test_eval_names_the_file_and_column_of_a_damaged_manifest(
    tiny_dir: Path, data_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import pyarrow.parquet as pq

    from gemnav_model.evaluate import main as eval_main

    good = pq.read_table(data_dir / "manifests" / "m_h0.parquet")
    cases = {
        "no_target.parquet": (good.drop_columns(["target"]), "column 'target' is missing"),
        "str_modality.parquet": (
            good.set_column(
                good.schema.get_field_index("modality"),
                "modality",
                pa.array([str(x) for x in good["modality"].to_pylist()]),
            ),
            "column 'modality' has type string, expected integer",
        ),
        "bad_meta.parquet": (
            good.replace_schema_metadata({b"gemnav": b"{not json"}),
            "damaged 'gemnav' metadata (not JSON",
        ),
    }
    for k, (name, (table, message)) in enumerate(cases.items()):
        path = tmp_path / name
        pq.write_table(table, path)
        argv = ["--model", str(tiny_dir), "--manifest", str(path)]
        argv += ["--frames", str(data_dir / "frames"), "--out", str(tmp_path / f"o{k}"), "--quiet"]
        assert eval_main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"gemnav-eval: error: {path}: ")
        assert message in err[0]


def test_eval_warns_when_nothing_decodes(
    tiny_dir: Path, data_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gemnav_model.evaluate import main as eval_main

    argv = ["--model", str(tiny_dir), "--manifest", str(data_dir / "manifests" / "m_h0.parquet")]
    argv += ["--frames", str(data_dir / "frames"), "--out", str(tmp_path / "o"), "--quiet"]
    assert eval_main([*argv, "--limit", "2"]) == 0
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    comb = m["sets"]["in_distribution"]["decode"]["continuous"]["combined"]
    err = capsys.readouterr().err
    # The untrained tiny model emits no parseable output (counted independently here).
    assert comb["n_decoded"] == 0
    assert "WARNING: in_distribution: only 0/2 outputs (0%) decode" in err
    assert "expected for the untrained base model" in err
