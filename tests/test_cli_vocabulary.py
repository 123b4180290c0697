"""One flag vocabulary: --version everywhere, --dtype / --device / --frames spelled alike,
every option with one line of help that ends with its default, no reST literals."""

from __future__ import annotations

import argparse
import importlib
import re

import pytest

from gemnav_data import cli as data_cli
from gemnav_data.cliopts import HelpFormatter, dtype_arg
from gemnav_data.manifest import SCHEMA_VERSION

SCRIPTS = {  # console script -> module:function, as pyproject.toml declares them
    "gemnav-data": "gemnav_data.cli:main",
    "gemnav-train": "gemnav_model.cli:train_main",
    "gemnav-eval": "gemnav_model.evaluate:main",
    "gemnav-model": "gemnav_model.cli:model_main",
    "gemnav-bench": "gemnav_model.latency:main",
}


def parsers() -> dict[str, argparse.ArgumentParser]:
    from gemnav_model import cli as model_cli
    from gemnav_model import evaluate, latency

    out = {f"gemnav-data {c}": data_cli._parser(c)._subparsers._group_actions[0].choices[c]
           for c in data_cli.COMMANDS}
    out["gemnav-train"] = model_cli._train_parser()
    tools = model_cli._model_parser()._subparsers._group_actions[0].choices  # type: ignore
    out.update({f"gemnav-model {k}": v for k, v in tools.items()})
    ev = argparse.ArgumentParser(prog="gemnav-eval", formatter_class=HelpFormatter)
    evaluate.add_arguments(ev)
    out["gemnav-eval"] = ev
    lat = argparse.ArgumentParser(prog="gemnav-bench latency", formatter_class=HelpFormatter)
    latency.add_latency_arguments(lat)
    out["gemnav-bench latency"] = lat
    return out


@pytest.mark.parametrize("argv", [
    ["gemnav-data"], ["gemnav-data", "extract"], ["gemnav-data", "build"], ["gemnav-train"],
    ["gemnav-eval"], ["gemnav-model"], ["gemnav-model", "make-tiny"], ["gemnav-bench"],
    ["gemnav-bench", "latency"],
])
def test_version_everywhere(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    module, func = SCRIPTS[argv[0]].split(":")
    main = getattr(importlib.import_module(module), func)
    with pytest.raises(SystemExit) as stop:
        main([*argv[1:], "--version"])
    out = capsys.readouterr().out
    assert stop.value.code in (0, None)
    assert re.fullmatch(rf"{' '.join(argv)} \d+\.\d+\.\d+ \(manifest schema v{SCHEMA_VERSION}"
                        r"(, reads v[\d, v]+)?\)\n", out), out


def test_every_option_has_one_help_line_with_its_default() -> None:
    for name, p in parsers().items():
        text = p.format_help()
        assert "``" not in text, f"{name}: reST literal in --help"
        for a in p._actions:
            if isinstance(a, argparse._HelpAction | argparse._SubParsersAction):
                continue
            shown = HelpFormatter(name)._get_help_string(a)
            assert shown and "\n" not in shown, f"{name} {a.option_strings or a.dest}: no help"
            valued = a.option_strings and a.nargs != 0 and not a.required
            if valued and not isinstance(a, argparse.BooleanOptionalAction):
                assert "default" in shown or "(required)" in shown, (
                    f"{name} {a.option_strings}: help does not say its default: {shown!r}")
            assert shown.count("(default") <= 1, f"{name} {a.option_strings}: {shown!r}"


def test_dtype_and_device_spellings() -> None:
    assert [dtype_arg(x) for x in ("fp32", "float32", "bf16", "bfloat16", "auto")] == [
        "float32", "float32", "bfloat16", "bfloat16", "auto"]
    ps = parsers()
    for name in ("gemnav-eval", "gemnav-bench latency", "gemnav-train"):
        p = ps[name]
        base = ["--manifest", "m", "--frames", "f", "--out", "o"] if name == "gemnav-eval" else []
        for spelling, value in (("fp32", "float32"), ("bf16", "bfloat16"), ("float32", "float32")):
            args = p.parse_args([*base, "--dtype", spelling])
            assert args.dtype == value, name
        assert p.parse_args(base).device in ("auto", None)  # train: None = TrainConfig's auto
        with pytest.raises(SystemExit):
            p.parse_args([*base, "--dtype", "half"])
        with pytest.raises(SystemExit):
            p.parse_args([*base, "--device", "gpu"])


def test_frames_help_says_either_form() -> None:
    for name, p in parsers().items():
        for a in p._actions:
            if "--frames" in a.option_strings:
                assert "FRAMES/<corpus> or FRAMES" in (a.help or ""), name


def test_extract_help_explains_the_table() -> None:
    text = parsers()["gemnav-data extract"].format_help()
    for col in ("dup", "badjpg", "nopose", "decim", "nan", "short", "segs"):
        assert f"{col} =" in text
