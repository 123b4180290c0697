"""gemnav-train refuses manifests (and warm starts) that disagree on a corpus's split; the run
folder records the split and the history stride in seconds; the policy warns on another
history spacing."""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from types import SimpleNamespace

import pytest
from manifest_fixtures import walking_store

from gemnav_data.cli import main
from gemnav_model.errors import GemNavModelError
from gemnav_model.policy import Policy
from gemnav_model.splitcheck import check_manifests, manifest_split, run_record


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("sc")
    store = walking_store(root / "scand", n_groups=10, n_frames=200)
    out = {}
    for name, flags in {"a": [], "b": ["--seed", "3", "--mix", "0,0,1"],
                        "other": ["--split-seed", "1"]}.items():
        out[name] = root / f"{name}.parquet"
        assert main(["build", "--frames", str(store), "--out", str(out[name]), "--quiet",
                     "--val-frac", "0.3", *flags]) == 0
    assert manifest_split(out["a"])["val"] != manifest_split(out["other"])["val"]
    return out


def test_same_split_mixes(built: dict[str, Path]) -> None:
    check_manifests([built["a"], built["b"]])          # another seed and mix: same split


def test_disagreeing_mix_is_refused_naming_both(built: dict[str, Path]) -> None:
    with pytest.raises(GemNavModelError) as err:
        check_manifests([built["a"], built["other"]])
    assert str(built["a"]) in str(err.value) and str(built["other"]) in str(err.value)
    assert "--split-seed" in str(err.value)


def test_warm_start_on_another_split_is_refused(built: dict[str, Path], tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    parent = run_record([built["a"]])
    json.dumps(parent)                                  # what gemnav.json stores
    assert parent["history_stride_s"] == {"scand": 0.05}
    check_manifests([built["b"]], parent, tmp_path)     # same split: fine
    with pytest.raises(GemNavModelError, match="warm-start run"):
        check_manifests([built["other"]], parent, tmp_path)
    check_manifests([built["other"]], {"name": "old run"}, tmp_path)
    assert "records no split" in capsys.readouterr().err


def test_policy_warns_on_another_history_spacing() -> None:
    fake = SimpleNamespace(history=2, run_info={"history_stride_s": {"scand": 0.05}})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert Policy.check_history_spacing(fake, 0.055) is None   # type: ignore[arg-type]
    with pytest.warns(UserWarning, match="0.5 s apart"):
        msg = Policy.check_history_spacing(fake, 0.5)              # type: ignore[arg-type]
    assert msg and "0.05" in msg
    no_history = SimpleNamespace(history=0, run_info=fake.run_info)
    assert Policy.check_history_spacing(no_history, 0.5) is None  # type: ignore[arg-type]
