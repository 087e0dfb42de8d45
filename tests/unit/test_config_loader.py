"""runtime.config: TOML -> frozen dataclasses (defaults, overrides, errors, dump round trip)."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field

import pytest

from estimator.backend.config import BackendConfig
from runtime.config import ConfigError, dump_toml, from_dict, load_config, to_dict


# ---------------------------------------------------------------- a small nested test tree
@dataclass(frozen=True)
class Deep:
    gain: float = 1.0
    count: int = 2


@dataclass(frozen=True)
class Cam:
    name: str = "cam"
    eye_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate_hz: float = 5.0


@dataclass(frozen=True)
class Inner:
    sigma_m: float = 0.5
    enabled: bool = True
    deep: Deep = field(default_factory=Deep)


@dataclass(frozen=True)
class Tree:
    name: str = "tree"
    tags: tuple[str, ...] = ("a", "b")
    inner: Inner = field(default_factory=Inner)
    cams: tuple[Cam, ...] = (Cam("left", (1.0, 0.0, 0.5)), Cam("right", (0.0, 1.0, 0.5), 10.0))

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("name must not be empty")


@dataclass(frozen=True)
class OuterDefaults:
    """The default of ``inner`` differs from Inner's own defaults, two levels deep."""

    inner: Inner = field(default_factory=lambda: Inner(sigma_m=5.0, deep=Deep(gain=9.0)))


@dataclass(frozen=True)
class NestedArray:
    """A nested table holding an array of tables (like a camera rig inside a sim config)."""

    label: str = "rig"
    rig: Tree = field(default_factory=Tree)


def write(tmp_path, text: str):
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


# ---------------------------------------------------------------- loading
def test_no_file_gives_defaults():
    assert load_config(BackendConfig) == BackendConfig()
    assert load_config(Tree, None) == Tree()


def test_overriding_one_nested_field_keeps_the_rest(tmp_path):
    cfg = load_config(Tree, write(tmp_path, "[inner.deep]\ngain = 4.0\n"))
    assert cfg.inner.deep == Deep(gain=4.0, count=2)
    assert cfg.inner.sigma_m == 0.5 and cfg.inner.enabled is True
    assert cfg.name == "tree" and cfg.tags == ("a", "b") and cfg.cams == Tree().cams


def test_top_level_override_of_backend_config(tmp_path):
    cfg = load_config(BackendConfig, write(tmp_path, 'robust_kernel = "huber"\nkernel_k = 2\n'))
    assert cfg.robust_kernel == "huber" and cfg.kernel_k == 2.0 and isinstance(cfg.kernel_k, float)
    assert cfg.gate_probability == BackendConfig().gate_probability


def test_section_selects_one_table_and_missing_section_gives_defaults(tmp_path):
    p = write(tmp_path, "[backend]\ngate_min_fused = 5\n[other]\nx = 1\n")
    assert load_config(BackendConfig, p, section="backend").gate_min_fused == 5
    assert load_config(BackendConfig, p, section="frontend") == BackendConfig()


def test_nested_override_keeps_the_outer_default_one_level_down():
    cfg = from_dict(OuterDefaults, {"inner": {"enabled": False}})
    assert cfg.inner == Inner(sigma_m=5.0, enabled=False, deep=Deep(gain=9.0))


def test_nested_override_keeps_the_outer_default_two_levels_down():
    cfg = from_dict(OuterDefaults, {"inner": {"deep": {"count": 7}}})
    assert cfg.inner == Inner(sigma_m=5.0, deep=Deep(gain=9.0, count=7))


@pytest.mark.parametrize(
    ("text", "name"),
    [
        ("no_such_key = 1\n", "no_such_key"),
        ("[inner]\nsigmaa_m = 1.0\n", "sigmaa_m"),
        ("[inner.deep]\ngian = 1.0\n", "gian"),
        ('[[cams]]\nname = "x"\nfov = 1.0\n', "fov"),
    ],
)
def test_unknown_key_is_an_error_naming_it(tmp_path, text, name):
    with pytest.raises(ConfigError, match=name):
        load_config(Tree, write(tmp_path, text))


@pytest.mark.parametrize(
    "text",
    [
        'kernel_k = "three"\n',
        "kernel_k = true\n",  # a bool is not a number
        "gate_min_fused = 3.5\n",
        "gate_min_fused = false\n",
        'moving_states = "lifting"\n',  # a string is not an array
        "moving_states = [1, 2]\n",
        "robust_kernel = 3\n",
    ],
)
def test_wrong_type_is_an_error(tmp_path, text):
    key = text.split(" ")[0]
    with pytest.raises(ConfigError, match=key):
        load_config(BackendConfig, write(tmp_path, text))


@pytest.mark.parametrize(
    "text",
    [
        "inner = 3\n",  # a table expected
        "[inner]\nenabled = 1\n",
        "[inner.deep]\ncount = 1.5\n",
        "cams = [1, 2]\n",
        "[[cams]]\neye_m = [1.0, 2.0]\n",  # fixed-length tuple
        "tags = [1]\n",
    ],
)
def test_wrong_type_in_nested_tree_is_an_error(tmp_path, text):
    with pytest.raises(ConfigError):
        load_config(Tree, write(tmp_path, text))


def test_failed_check_becomes_config_error(tmp_path):
    with pytest.raises(ConfigError, match="robust_kernel"):
        load_config(BackendConfig, write(tmp_path, 'robust_kernel = "tukey"\n'))
    with pytest.raises(ConfigError, match="name must not be empty"):
        load_config(Tree, write(tmp_path, 'name = ""\n'))


def test_missing_file_and_bad_toml_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(BackendConfig, tmp_path / "nope.toml")
    with pytest.raises(ConfigError):
        load_config(BackendConfig, write(tmp_path, "kernel_k = = 1\n"))


def test_array_of_tables_fills_a_tuple_of_dataclasses(tmp_path):
    text = '[[cams]]\nname = "top"\neye_m = [0.1, 0.2, 0.3]\n\n[[cams]]\nname = "side"\n'
    cfg = load_config(Tree, write(tmp_path, text))
    # The array replaces the default tuple; missing fields of each entry take Cam's defaults.
    assert cfg.cams == (Cam("top", (0.1, 0.2, 0.3)), Cam("side"))
    assert all(isinstance(c, Cam) for c in cfg.cams) and isinstance(cfg.cams[0].eye_m, tuple)
    assert cfg.inner == Inner()
    assert load_config(Tree, write(tmp_path, "cams = []\n")).cams == ()


def test_loaded_config_is_frozen(tmp_path):
    cfg = load_config(Tree, write(tmp_path, "[inner]\nsigma_m = 2\n"))
    with pytest.raises(AttributeError):
        cfg.inner.sigma_m = 1.0  # type: ignore[misc]


# ---------------------------------------------------------------- dump round trip
@pytest.mark.parametrize(
    "cfg",
    [
        BackendConfig(),
        BackendConfig(
            robust_kernel="huber",
            kernel_k=2.5,
            moving_states=("lifting", "placing"),
            republish_period_s=0.0,
        ),
        BackendConfig(moving_states=()),
    ],
)
def test_dump_toml_parses_back_to_an_equal_backend_config(cfg):
    text = dump_toml(cfg)
    assert from_dict(BackendConfig, tomllib.loads(text)) == cfg


@pytest.mark.parametrize(
    "cfg",
    [
        Tree(),
        Tree(
            name='q"uo\\te',
            tags=(),
            inner=Inner(sigma_m=1e-9, enabled=False, deep=Deep(-3.5, 0)),
            cams=(Cam("solo", (1e20, -0.0, 3.0), float("inf")),),
        ),
        Tree(cams=()),
    ],
)
def test_dump_toml_parses_back_to_an_equal_nested_config(cfg):
    text = dump_toml(cfg)
    assert from_dict(Tree, tomllib.loads(text)) == cfg
    assert tomllib.loads(text) == to_dict(cfg)


def test_dump_toml_with_prefix_nests_under_a_section():
    # What `posegrasp <node> --dump-config` prints.
    text = dump_toml(Tree(), prefix="tree.")
    assert text.startswith("[tree]\n")
    assert from_dict(Tree, tomllib.loads(text)["tree"]) == Tree()


def test_dump_toml_array_of_tables_inside_a_nested_table():
    text = dump_toml(NestedArray())
    assert from_dict(NestedArray, tomllib.loads(text)) == NestedArray()


def test_dump_toml_escapes_control_characters_in_strings():
    cfg = Tree(name="two\nlines\tand\x01")
    assert from_dict(Tree, tomllib.loads(dump_toml(cfg))) == cfg
