"""Config model: validation, YAML and the shipped ROS parameter file."""

from __future__ import annotations

import pytest

from conftest import ROOT
from super4dr_core.config import dump_yaml, flatten, from_dict, load_yaml, to_dict, unflatten
from super4dr_core.errors import ConfigError
from super4dr_core.odometry import OdometryConfig
from super4dr_core.pipeline import PipelineConfig
from super4dr_ros.config import OdomNodeConfig


def test_shipped_params_file_equals_the_defaults():
    assert load_yaml(OdomNodeConfig, ROOT / "config" / "odom_node.yaml") == OdomNodeConfig()


def test_validation_errors_name_the_key():
    with pytest.raises(ConfigError, match="registration.max_iteration"):
        from_dict(OdometryConfig, {"registration": {"max_iteration": 3}})
    with pytest.raises(ConfigError, match="preprocess.max_range_m must be a number"):
        from_dict(OdometryConfig, {"preprocess": {"max_range_m": "far"}})
    with pytest.raises(ConfigError, match="min_range_m < max_range_m"):
        from_dict(OdometryConfig, {"preprocess": {"min_range_m": 50.0, "max_range_m": 10.0}})
    with pytest.raises(ConfigError, match="estimator must be one of"):
        from_dict(OdometryConfig, {"estimator": "magic"})
    with pytest.raises(ConfigError, match="7 values"):
        from_dict(PipelineConfig, {"extrinsics": {"base_radar": [1.0, 2.0]}})


def test_int_accepted_for_float_and_yaml_roundtrip(tmp_path):
    cfg = from_dict(PipelineConfig, {"preprocess": {"max_range_m": 80}, "fields": {"velocity": "doppler"}})
    assert cfg.preprocess.max_range_m == 80.0 and isinstance(cfg.preprocess.max_range_m, float)
    dump_yaml(cfg, tmp_path / "c.yaml")
    assert load_yaml(PipelineConfig, tmp_path / "c.yaml") == cfg
    assert from_dict(PipelineConfig, unflatten(flatten(to_dict(cfg)))) == cfg


def test_ranges_are_checked_like_any_other_value():
    with pytest.raises(ConfigError, match=r"registration.max_iterations must be in \[1, 100\], got -3"):
        from_dict(OdometryConfig, {"registration": {"max_iterations": -3}})
    with pytest.raises(ConfigError, match=r"preprocess.max_range_m must be in \[0.0, inf\]"):
        from_dict(OdometryConfig, {"preprocess": {"max_range_m": -1.0}})


def test_every_node_parameter_is_described_with_its_kind_and_default():
    """The field comments are the parameters' descriptions (`ros2 param describe`, `--help`): none is blank."""
    from super4dr_core.config import describe
    from super4dr_ros.config import MapNodeConfig

    for cls in (OdomNodeConfig, MapNodeConfig):
        specs = {s.name: s for s in describe(cls)}
        assert set(specs) == set(flatten(to_dict(cls()))), cls
        assert not [n for n, s in specs.items() if not s.description], cls
    specs = {s.name: s for s in describe(OdomNodeConfig)}
    s = specs["registration.max_iterations"]
    assert (s.kind, s.default, s.range, s.description) == ("int", 10, (1, 100), "ICP iterations per scan at most")
    assert specs["input.qos"].choices == ("sensor_data", "reliable")
    assert specs["registration.motion_prior_std"].kind == "float_list"
    assert specs["fields.velocity_aliases"].kind == "str_list"
    # a comment block above a field, not the previous field's inline comment
    assert specs["map.path_max_poses"].description.startswith("the published path (nav_msgs/Path)")


def test_a_sections_own_defaults_hold_where_a_mapping_leaves_keys_out():
    """map_optimizer_node refines the keyframe rotations by default (its poses are the odometry's) while the
    library's optimizer does not: the node's declared parameters, a partial mapping and its shipped file all keep
    that."""
    from super4dr_core.config import describe
    from super4dr_core.mapping.config import MapOptimizerConfig
    from super4dr_ros.config import MapNodeConfig

    assert not MapOptimizerConfig().poses.enabled and MapNodeConfig().optimizer.poses.enabled
    declared = {s.name: s.default for s in describe(MapNodeConfig)}
    assert declared["optimizer.poses.enabled"] is True and declared["optimizer.poses.lr_translation"] == 0.0
    assert declared["optimizer.iterations"] == MapOptimizerConfig().iterations
    cfg = from_dict(MapNodeConfig, {"optimizer": {"iterations": 5, "poses": {"reg_weight": 0.1}}})
    assert cfg.optimizer.poses.enabled and cfg.optimizer.poses.lr_translation == 0.0
    assert cfg.optimizer.poses.reg_weight == 0.1 and cfg.optimizer.iterations == 5
    assert cfg.optimizer.width == MapNodeConfig().optimizer.width and cfg.keyframes == MapNodeConfig().keyframes
    assert load_yaml(MapNodeConfig, ROOT / "config" / "map_optimizer.yaml") == MapNodeConfig()
