import dataclasses

import pytest

from guide.config.base import ConfigError, from_dict, override, select, to_dict


@dataclasses.dataclass(frozen=True)
class Inner:
    a: int = 1
    b: tuple[float, ...] = (0.5, 1.5)


@dataclasses.dataclass(frozen=True)
class Outer:
    inner: Inner = Inner()
    name: str = "x"


def test_select_lists_valid_names():
    with pytest.raises(ConfigError, match="valid presets: a, b"):
        select({"b": 1, "a": 2}, "c")
    assert select({"a": 2}, "a") == 2


def test_override_nested_and_unknown():
    cfg = override(Outer(), {"inner.a": 5}, name="y")
    assert cfg.inner.a == 5 and cfg.name == "y"
    with pytest.raises(ConfigError, match="valid fields: a, b"):
        override(Outer(), {"inner.c": 1})
    with pytest.raises(ConfigError, match="valid fields: inner, name"):
        override(Outer(), nope=1)


def test_dict_round_trip_and_strictness():
    cfg = Outer(inner=Inner(a=3, b=(1.0, 2.0, 3.0)))
    d = to_dict(cfg)
    assert d == {"inner": {"a": 3, "b": [1.0, 2.0, 3.0]}, "name": "x"}
    assert from_dict(Outer, d) == cfg
    d["inner"]["zzz"] = 1
    with pytest.raises(ConfigError, match="zzz"):
        from_dict(Outer, d)
    # a field added later (it has a default) is filled in; strict mode refuses it
    assert from_dict(Outer, {"inner": {"a": 1, "b": [1.0]}}).name == "x"
    with pytest.raises(ConfigError, match="missing field 'name'"):
        from_dict(Outer, {"inner": {"a": 1, "b": [1.0]}}, strict=True)


@dataclasses.dataclass(frozen=True)
class NoDefault:
    a: int


def test_missing_field_without_default_raises():
    with pytest.raises(ConfigError, match="missing field 'a'"):
        from_dict(NoDefault, {})


def test_parse_overrides_reads_literals_and_bare_strings():
    from guide.config.base import parse_overrides

    over = parse_overrides(["dagger.beta_time_fraction=0.5", "env.depth_backend=torch",
                            "env.terrain.size=12", "ppo.clip=(0.1, 0.2)"])  # fmt: skip
    assert over == {"dagger.beta_time_fraction": 0.5, "env.depth_backend": "torch",
                    "env.terrain.size": 12, "ppo.clip": (0.1, 0.2)}  # fmt: skip
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_overrides(["no-equals-sign"])
