"""common.config: config dataclasses from a mapping and dotted ``KEY=VALUE`` overrides (typed YAML scalars)."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from common.config import ConfigError, apply_overrides, build_config, config_to_dict, parse_override
from services.recorder.config import Config as RecorderConfig
from tests.fixtures.ticker.config import Config as TickerConfig


@dataclass
class Filter:
    cutoff_hz: float = 5.0
    order: int = 2
    label: str = "lowpass"


@dataclass
class Demo:
    rate_hz: float = 10.0
    count: int = 3
    enabled: bool = False
    name: str = "demo"
    arms: list[str] = field(default_factory=lambda: ["left", "right"])
    gains: dict[str, float] = field(default_factory=dict)
    filter: Filter = field(default_factory=Filter)


# --------------------------------------------------------------------------------------------------
# parse_override / apply_overrides


@pytest.mark.parametrize(
    ("item", "path", "value"),
    [
        ("rate_hz=5", ["rate_hz"], 5),
        ("rate_hz=2.5", ["rate_hz"], 2.5),
        ("enabled=true", ["enabled"], True),
        ("enabled=off", ["enabled"], False),  # YAML 1.1 booleans, as PyYAML reads them
        ("name=hello world", ["name"], "hello world"),
        ("name='42'", ["name"], "42"),  # quoting keeps a number a string
        ("name=", ["name"], ""),
        ("name=null", ["name"], None),
        ("arms=[left, right, up]", ["arms"], ["left", "right", "up"]),
        ("gains={a: 1, b: 2.5}", ["gains"], {"a": 1, "b": 2.5}),
        ("filter.cutoff_hz=12.5", ["filter", "cutoff_hz"], 12.5),
        ("a.b.c=x=y", ["a", "b", "c"], "x=y"),  # only the first = splits
        (" rate_hz =7", ["rate_hz"], 7),
    ],
)
def test_parse_override_reads_typed_yaml_scalars(item, path, value):
    assert parse_override(item) == (path, value)


@pytest.mark.parametrize("item", ["rate_hz", "=5", " =5", ""])
def test_an_override_without_key_or_equals_is_refused(item):
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_override(item)


def test_an_override_whose_value_is_not_yaml_is_refused_with_the_item():
    with pytest.raises(ConfigError, match="arms=\\[left"):
        parse_override("arms=[left")


def test_apply_overrides_sets_dotted_paths_on_a_copy():
    data = {"rate_hz": 1.0, "filter": {"order": 4}}
    out = apply_overrides(data, ["filter.cutoff_hz=9", "rate_hz=3", "new.deep.key=1"])
    assert out == {"rate_hz": 3, "filter": {"order": 4, "cutoff_hz": 9}, "new": {"deep": {"key": 1}}}
    assert data == {"rate_hz": 1.0, "filter": {"order": 4}}, "the input mapping is left alone"


def test_later_overrides_win():
    assert apply_overrides({}, ["count=1", "count=2"]) == {"count": 2}


# --------------------------------------------------------------------------------------------------
# build_config


def test_defaults_when_nothing_is_given():
    assert build_config(Demo) == Demo()
    assert build_config(Demo, None, []) == Demo()


def test_values_from_the_mapping_then_the_overrides():
    cfg = build_config(
        Demo,
        {"rate_hz": 20, "name": "from-file", "filter": {"order": 4}},
        ["rate_hz=30", "filter.cutoff_hz=1.5", "enabled=yes", "arms=[left]", "gains={j1: 0.5}"],
    )
    assert cfg.rate_hz == 30.0 and isinstance(cfg.rate_hz, float)
    assert cfg.name == "from-file"
    assert cfg.enabled is True
    assert cfg.arms == ["left"]
    assert cfg.gains == {"j1": 0.5}
    assert cfg.filter == Filter(cutoff_hz=1.5, order=4)


def test_a_quoted_number_override_stays_a_string():
    assert build_config(Demo, {}, ["name='007'"]).name == "007"


def test_an_unknown_field_is_refused_and_named():
    with pytest.raises(ConfigError) as info:
        build_config(Demo, {"rate_hertz": 3})
    msg = str(info.value)
    assert "'rate_hertz'" in msg and "Demo" in msg
    assert "rate_hz" in msg, "the message lists the fields there are"


def test_an_unknown_field_from_an_override_is_refused_and_named():
    with pytest.raises(ConfigError, match="'nope'"):
        build_config(Demo, {}, ["nope=1"])


def test_an_unknown_nested_field_is_refused_and_named():
    # A typo in a dotted override (``filter.cutof_hz``) must not be dropped in silence: the service
    # would run with the default while the operator believes the override took effect.
    with pytest.raises(ConfigError, match="cutof_hz"):
        build_config(Demo, {}, ["filter.cutof_hz=12"])


def test_an_unknown_nested_field_in_the_mapping_is_refused_too():
    with pytest.raises(ConfigError, match="cutof_hz"):
        build_config(Demo, {"filter": {"cutof_hz": 12}})


@pytest.mark.parametrize(
    ("override", "field_name"),
    [
        ("rate_hz=fast", "rate_hz"),
        ("count=many", "count"),
        ("count=1.5", "count"),
        ("enabled=maybe", "enabled"),
        ("arms=left", "arms"),
        ("arms=[1, 2]", "arms"),
        ("filter=3", "filter"),
        ("filter.order=high", "filter.order"),
        ("gains={a: b}", "gains"),
    ],
)
def test_a_value_of_the_wrong_type_is_refused_and_names_the_field(override, field_name):
    with pytest.raises(ConfigError) as info:
        build_config(Demo, {}, [override])
    assert field_name in str(info.value)


def test_numbers_given_as_strings_are_converted_where_a_number_is_expected():
    # strict=False: a deploy file's "5" for a float field is a 5.0 (YAML quoting is easy to get wrong).
    assert build_config(Demo, {"rate_hz": "5"}).rate_hz == 5.0


def test_build_config_wants_a_dataclass():
    with pytest.raises(TypeError):
        build_config(dict, {})


def test_config_to_dict_is_plain_data_with_every_field():
    assert config_to_dict(Demo()) == {
        "rate_hz": 10.0, "count": 3, "enabled": False, "name": "demo", "arms": ["left", "right"],
        "gains": {}, "filter": {"cutoff_hz": 5.0, "order": 2, "label": "lowpass"},
    }  # fmt: skip


def test_config_to_dict_of_a_built_config_lists_the_fields_left_at_their_default():
    # Services log ``configuring: config_to_dict(config)`` (and may publish it): a field left at its
    # default must be there too, or the log says nothing of e.g. the ticker's crash_after_s.
    cfg = build_config(Demo, {"name": "x"}, ["filter.order=3"])
    assert config_to_dict(cfg) == {
        "rate_hz": 10.0, "count": 3, "enabled": False, "name": "x", "arms": ["left", "right"],
        "gains": {}, "filter": {"cutoff_hz": 5.0, "order": 3, "label": "lowpass"},
    }  # fmt: skip
    ticker = config_to_dict(build_config(TickerConfig, {"rate_hz": 5}))
    assert ticker == {"rate_hz": 5.0, "arms": ["left", "right"], "crash_after_s": 0.0, "hang_after_s": 0.0,
                      "stuck_on_stop": False, "configure_s": 0.0}


def test_the_real_service_configs_build_from_overrides():
    ticker = build_config(TickerConfig, {"rate_hz": 5}, ["arms=[left]", "crash_after_s=0.5"])
    assert ticker.rate_hz == 5.0 and ticker.arms == ["left"] and ticker.crash_after_s == 0.5
    assert build_config(TickerConfig).arms == ["left", "right"]
    rec = build_config(RecorderConfig, {}, ["image_rate_hz=0", "out=/tmp/x.rrd"])
    assert rec.image_rate_hz == 0.0 and rec.out == "/tmp/x.rrd"
    with pytest.raises(ConfigError, match="image_rate_hz"):
        build_config(RecorderConfig, {}, ["image_rate_hz=often"])
