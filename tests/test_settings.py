"""Settings are checked, type and range, before any work (issue 9): recipes, flags, profiles."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import pytest
from manifest_fixtures import walking_store

from gemnav_data.build import BuildConfig, config_from_dict
from gemnav_data.cli import main
from gemnav_data.errors import GemNavDataError
from gemnav_data.recipes import check_settings


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return walking_store(tmp_path_factory.mktemp("frames") / "scand", n_groups=4, n_frames=200)


def build(capsys: pytest.CaptureFixture[str], store: Path, out: Path,
          *argv: str) -> tuple[int, str]:
    rc = main(["build", "--frames", str(store), "--out", str(out), "--quiet", *argv])
    text = capsys.readouterr()
    return rc, text.out + text.err


@pytest.mark.parametrize("line", ['d_max_m = "far"', "mix = 5", 'goal_radius_m = "x"',
                                  'rotation_max_deg = "x"', 'behind_x_m = "x"', 'flip = "no"',
                                  'val_only = "no"', "history = 1000000", "mix = [1, 1]",
                                  "mix = [1, nan, 1]", "seed = 1.5", "stride = true",
                                  "behind_x_m = -inf", 'sampler = 3'])
def test_bad_recipe_values_are_named_before_work(store: Path, tmp_path: Path, capsys,
                                                 line: str) -> None:
    recipe = tmp_path / "r.toml"
    recipe.write_text(line + "\n")
    out = tmp_path / "m.parquet"
    rc, text = build(capsys, store, out, "--recipe", str(recipe))
    key = line.split(" ")[0]
    assert rc == 2 and f"{recipe}: invalid build config" in text and f" {key} = " in text
    assert len(text.strip().splitlines()) == 1
    assert "Traceback" not in text and not out.exists()


@pytest.mark.parametrize("flags", [["--mix", "nan,1,1"], ["--behind-x", "nan"],
                                   ["--history", "1000000"], ["--d-max", "inf"],
                                   ["--goal-radius", "nan"], ["--val-frac", "nan"]])
def test_bad_flag_values_are_named_before_work(store: Path, tmp_path: Path, capsys,
                                               flags: list[str]) -> None:
    out = tmp_path / "m.parquet"
    rc, text = build(capsys, store, out, *flags)
    key = {"--mix": "mix", "--behind-x": "behind_x_m", "--history": "history",
           "--d-max": "d_max_m", "--goal-radius": "goal_radius_m",
           "--val-frac": "val_frac"}[flags[0]]
    assert rc == 2 and f" {key} = " in text
    assert len(text.strip().splitlines()) == 1 and not out.exists()


def test_every_problem_at_once_and_good_values_pass() -> None:
    with pytest.raises(GemNavDataError) as err:
        config_from_dict({"flip": "no", "history": -1, "mix": [1, 2]}, "r.toml")
    text = str(err.value)
    assert "flip" in text and "history" in text and "mix" in text
    cfg = config_from_dict({"flip": False, "mix": [1, 0, 2], "d_max_m": 10, "val_only": True},
                           "r.toml")
    assert cfg == {"flip": False, "mix": (1.0, 0.0, 2.0), "d_max_m": 10.0, "val_only": True}
    assert BuildConfig(**cfg).validate() == []


@dataclass(frozen=True)
class Example:
    n: int = 1
    x: float = 0.0
    on: bool = False
    name: str = ""
    mode: Literal["a", "b"] = "a"
    maybe: bool | None = None
    pair: tuple[float, float] = (0.0, 0.0)
    names: tuple[str, ...] = ()


@pytest.mark.parametrize("key, value, why", [
    ("n", True, "integer"), ("n", 1.0, "integer"), ("n", "1", "integer"), ("n", 11, "[0, 10]"),
    ("x", float("nan"), "finite"), ("x", float("inf"), "finite"), ("x", "1", "number"),
    ("on", "no", "true or false"), ("on", 0, "true or false"), ("name", 3, "string"),
    ("mode", "c", "one of"), ("maybe", "no", "true or false"), ("pair", [1.0], "2 values"),
    ("pair", [1.0, float("nan")], "element 1"), ("names", ["a", 1], "element 1"),
    ("pair", 3.0, "list"),
])
def test_check_settings_rejects(key: str, value: object, why: str) -> None:
    clean, problems = check_settings(Example, {key: value}, {"n": (0, 10)})
    assert len(problems) == 1 and why in problems[0] and key not in clean


def test_check_settings_accepts_and_normalises() -> None:
    values = {"n": 3, "x": 2, "on": True, "mode": "b", "maybe": None, "pair": [1, 2],
              "names": ["a", "b"], "other": object}
    clean, problems = check_settings(Example, values, {"n": (0, 10)})
    assert problems == []
    assert clean["x"] == 2.0 and isinstance(clean["x"], float)
    assert clean["pair"] == (1.0, 2.0) and clean["names"] == ("a", "b")
    assert clean["other"] is object  # not a field: left to the caller
