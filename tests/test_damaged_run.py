"""A damaged run folder (gemnav.json, adapter_config.json, a token map) is one error naming the
file, never a JSON traceback: a borrowed run folder is user input like any other."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from gemnav_data.errors import GemNavDataError
from gemnav_model.lora import ADAPTER_CONFIG, ADAPTER_WEIGHTS, read_adapter_config
from gemnav_model.run import RUN_INFO_FILE, read_run_info
from gemnav_model.tokens import TokenMap

DAMAGE = [b"{not json", b"[1, 2, 3]", b"\xff\xfe\x00garbage", b""]


@pytest.mark.parametrize("payload", DAMAGE)
def test_damaged_run_info_names_the_file(tmp_path: Path, payload: bytes) -> None:
    (tmp_path / RUN_INFO_FILE).write_bytes(payload)
    with pytest.raises(GemNavDataError, match=re.escape(RUN_INFO_FILE)) as err:
        read_run_info(tmp_path)
    assert "\n" not in str(err.value) and "damaged" in str(err.value)


@pytest.mark.parametrize("payload", DAMAGE)
def test_damaged_adapter_config_names_the_file(tmp_path: Path, payload: bytes) -> None:
    (tmp_path / ADAPTER_CONFIG).write_bytes(payload)
    (tmp_path / ADAPTER_WEIGHTS).write_bytes(b"")
    with pytest.raises(GemNavDataError, match=re.escape(ADAPTER_CONFIG)):
        read_adapter_config(tmp_path)


@pytest.mark.parametrize("payload", DAMAGE)
def test_damaged_token_map_names_the_file(tmp_path: Path, payload: bytes) -> None:
    path = tmp_path / "tokens.json"
    path.write_bytes(payload)
    with pytest.raises(GemNavDataError, match=r"tokens\.json"):
        TokenMap.load(path)
