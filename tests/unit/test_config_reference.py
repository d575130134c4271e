"""docs/config-reference.md is the config schema rendered (`hmmpc_common.configdoc`): a
changed key, range, unit, default or doc without a regenerated file fails here."""

import dataclasses
from pathlib import Path

import pytest

from hmmpc_common.configdoc import ConfigFile, TableSpec, render
from hmmpc_common.configschema import param
from hmmpc_offboard.evaluation.config_catalog import REFERENCE_INTRO, REFERENCE_TITLE, config_files

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = ROOT / "docs" / "config-reference.md"


def test_the_committed_reference_is_the_schema_rendered():
    text = render(config_files(), title=REFERENCE_TITLE, intro=REFERENCE_INTRO)
    committed = REFERENCE.read_text(encoding="utf-8") if REFERENCE.exists() else ""
    assert committed == text, (
        "docs/config-reference.md is stale: run python tools/config_reference.py"
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Inner:
    """``[top.inner]``: a nested table."""

    gain: float = param(2.0, lo=0.0, lo_open=True, hi=10.0, unit="Hz", doc="how fast")


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Top:
    mode: str = param("a", choices=("a", "b"))
    # what the comment says
    limits_m: tuple[float, ...] = param((1.0, 2.0), lo=-5.0, hi=5.0, length=2, unit="m")
    needed: int = param(lo=1)
    inner: _Inner = dataclasses.field(default_factory=_Inner)


def _one(**notes: str) -> str:
    f = ConfigFile(
        "Test files",
        "x/*.toml",
        "load_x",
        "About.",
        (TableSpec("top", _Top),),
        notes=tuple(notes.items()),
    )
    return render([f], title="T", intro="I")


def test_every_key_shows_its_type_unit_range_default_and_doc():
    text = _one(**{"top.mode": "picks a"})
    assert '| `mode` | string | - | one of "a", "b" | "a" | picks a |' in text
    assert "| `limits_m` | 2 x number | m | [-5, 5] | [1.0, 2.0] | what the comment says |" in text
    assert "| `needed` | integer | - | [1, inf] | required | - |" in text
    assert "### `[top.inner]`" in text and "`[top.inner]`: a nested table." in text
    assert "| `gain` | number | Hz | (0, 10] | 2.0 | how fast |" in text


def test_a_note_for_a_key_that_does_not_exist_is_refused():
    with pytest.raises(ValueError, match=r"top\.gone"):
        _one(**{"top.gone": "stale"})
