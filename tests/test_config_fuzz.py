"""Property tests: whatever the input, the loader returns a config or raises ConfigError, nothing else."""

from __future__ import annotations

import pytest

import copy
from typing import Any

import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from hw_config import ConfigError, FleetConfig, bundled, from_dict
from hw_config._yaml import parse_yaml
from tests.conftest import fuzz_examples

FLEET_FILE = bundled("fleets/platoon4-robot.yaml")
FLEET = yaml.safe_load(FLEET_FILE.read_text())

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(), st.integers(min_value=-(10**400), max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20),
    st.sampled_from(["../robots/rosbot2.yaml", "/", "", "\x00", "r1", "robot", "full", "fleet", "x" * 5000]),
)
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                      max_leaves=8)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, prefix + (i,))
    return out


@st.composite
def mutated_fleets(draw: st.DrawFn) -> Any:
    data: Any = copy.deepcopy(FLEET)
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(data)
        path = draw(st.sampled_from(paths))
        action = draw(st.sampled_from(["replace", "delete", "add"]))
        if not path:
            data = draw(values) if action == "replace" else data
            continue
        parent = data
        for k in path[:-1]:
            parent = parent[k]
        if action == "replace":
            parent[path[-1]] = draw(values)
        elif action == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(st.one_of(st.text(max_size=10), st.integers()))] = draw(values)
        else:
            parent.insert(path[-1], draw(values))
    return data


@pytest.mark.slow
@settings(max_examples=fuzz_examples(3000))
@given(mutated_fleets())
def test_mutated_fleet_gives_config_or_config_error(data: Any) -> None:
    try:
        cfg = from_dict(data, file="f.yaml", base_dir=FLEET_FILE.parent)
    except ConfigError as exc:
        assert exc.issues and all(str(i).startswith("f.yaml: ") or "robot" in str(i) for i in exc.issues)
    else:
        assert isinstance(cfg, FleetConfig) and data["kind"] == "fleet"


def test_unmutated_fleet_dict_is_valid() -> None:
    assert isinstance(from_dict(copy.deepcopy(FLEET), base_dir=FLEET_FILE.parent), FleetConfig)


yaml_ish = st.text(alphabet=st.sampled_from(list("kind: robot\n-[]{}&*!<>|'\",.#?%@`0123456789e+.nan\t \x00\x85")),
                   max_size=200)


@settings(max_examples=fuzz_examples(3000))
@given(st.one_of(st.text(max_size=200), yaml_ish))
def test_random_text_only_raises_config_error(text: str) -> None:
    try:
        data, _ = parse_yaml(text, "t.yaml")
    except ConfigError as exc:
        assert len(exc.issues) == 1
        return
    try:
        from_dict(data, file="t.yaml")
    except ConfigError:
        pass
