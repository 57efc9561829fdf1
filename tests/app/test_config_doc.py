"""docs/CONFIG.md is the one place the settings are documented: every one is there, with its default."""
import re
from pathlib import Path

from app.settings import Settings

DOC = Path(__file__).parents[2] / "docs" / "CONFIG.md"


def _documented() -> dict[str, str]:
    """The table rows of CONFIG.md: variable -> its default column."""
    rows = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"\|\s*`([A-Z0-9_]+)`\s*\|\s*([^|]*?)\s*\|", line)
        if m:
            rows[m.group(1)] = m.group(2)
    return rows


def _shown(default) -> str:
    """How CONFIG.md writes a default."""
    if isinstance(default, bool):
        return str(default).lower()
    if default is None:
        return "unset"
    if default == "":
        return "empty"
    return str(default)


def test_every_setting_is_documented_with_its_default():
    rows = _documented()
    for name, field in Settings.model_fields.items():
        env = field.validation_alias.choices[0] if field.validation_alias else f"CADPOSE_{name.upper()}"
        assert env in rows, f"{env} is not in docs/CONFIG.md"
        if field.default_factory is not None:
            continue  # computed at start (the data dir): the doc says where
        doc, default = rows[env].strip("`"), field.default
        if isinstance(default, (int, float)) and not isinstance(default, bool):
            assert float(doc) == float(default), (env, doc, default)
        else:
            assert doc == _shown(default), (env, doc, default)


def test_the_doc_names_no_setting_that_is_gone():
    known = {f.validation_alias.choices[0] if f.validation_alias else f"CADPOSE_{n.upper()}"
             for n, f in Settings.model_fields.items()}
    stale = [v for v in _documented() if v.startswith("CADPOSE_") and v not in known]
    assert not stale, stale


def test_an_empty_variable_is_the_same_as_unset(monkeypatch):
    """`VAR=` (a compose file's blank entry) gives the default, not Path("") == "." (which a
    worker would try to load as a weights file) nor an int parse error."""
    monkeypatch.setenv("CADPOSE_DETECTOR_SEVERAL_WEIGHTS", "")
    monkeypatch.setenv("CADPOSE_MIN_IMAGE_SIDE", "")
    monkeypatch.setenv("CADPOSE_DETECTOR_SEVERAL", "")
    s = Settings()
    assert s.detector_several_weights is None
    assert s.min_image_side == Settings.model_fields["min_image_side"].default
    assert s.detector_several is True
    monkeypatch.setenv("CADPOSE_MIN_IMAGE_SIDE", "300")  # a set one still counts
    assert Settings().min_image_side == 300
