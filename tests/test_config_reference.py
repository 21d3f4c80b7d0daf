"""docs/config_reference.md is the schema's own text: generated, complete and exact."""

import dataclasses
import re
import tomllib
import typing

import pytest

from porisph_jax import config, config_reference


def _sections(text: str) -> dict[str, dict[str, list[str]]]:
    """heading name -> key -> its table cells (allowed, default, definition)."""
    out: dict[str, dict[str, list[str]]] = {}
    current = None
    for line in text.splitlines():
        head = re.match(r"^## \[\[?(\w+)\]\]?$", line)
        if head:
            current = out.setdefault(head[1], {})
            continue
        row = re.match(r"^\| `(\w+)` \| (.*) \|$", line)
        if row and current is not None:
            current[row[1]] = [c.strip() for c in re.split(r"(?<!\\)\|", row[2])]
    return out


@pytest.fixture(scope="module")
def committed() -> str:
    return config_reference.DOC_PATH.read_text()


def test_committed_reference_is_the_generated_text(committed):
    assert committed == config_reference.reference(), (
        "docs/config_reference.md is stale: run `python -m porisph_jax.config_reference`"
    )


def test_every_section_and_field_is_documented(committed):
    sections = _sections(committed)
    assert list(sections) == list(config._TOP_LEVEL)
    hints = typing.get_type_hints(config.SceneConfig)
    for name in config._TOP_LEVEL:
        candidates = [hints[name], *typing.get_args(hints[name])]
        cls = next((t for t in candidates if dataclasses.is_dataclass(t)), None)
        if cls is None:  # a free-form table ([validation])
            continue
        fields = {f.name for f in dataclasses.fields(cls)}
        assert fields <= set(sections[name]), (name, fields - set(sections[name]))


def test_documented_keys_are_accepted_and_others_refused():
    """Each documented key of [scene] / [physics] / [numerics] parses; a near miss does not."""
    box = {"shape": "box", "min": [0.0, 0.0], "max": [1.0, 1.0]}
    for name in ("scene", "physics", "numerics"):
        for key in config_reference.section_keys(name):
            value = getattr(config.parse_config({"fluid": [box]}), name).__dict__[key]
            raw = {name: {key: list(value) if isinstance(value, tuple) else value}}
            config.parse_config({**raw, "fluid": [box]})
        with pytest.raises(config.ConfigError, match="unknown key"):
            config.parse_config({name: {"not_a_key": 1}, "fluid": [box]})


def test_documented_defaults_are_the_parsed_defaults(committed):
    """A default written as TOML reads back as the value parse_config fills in (2D)."""
    cfg = config.parse_config(
        {"fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [1.0, 1.0]}]}, "<dict>"
    )
    sections = _sections(committed)
    checked = 0
    for name in ("scene", "physics", "numerics"):
        for key, (_, default, _) in sections[name].items():
            literal = re.fullmatch(r"`([^`]*)`(?: \(2D\).*)?", default)
            if literal is None:
                continue
            value = tomllib.loads(f"v = {literal[1]}")["v"]
            expected = getattr(getattr(cfg, name), key)
            assert value == (list(expected) if isinstance(expected, tuple) else expected), key
            checked += 1
    assert checked >= 20
