"""The typed config: the paper-faithful reading, CLI overrides and validation."""

import argparse
import dataclasses

import pytest

from ffinet_pyg.cli import add_config_args, config_from_args, given_config_fields
from ffinet_pyg.config import PAPER_FAITHFUL, FFINetConfig


def parse(*argv):
    parser = argparse.ArgumentParser()
    add_config_args(parser)
    return parser.parse_args(list(argv))


def test_paper_faithful_is_one_flag_away():
    args = parse("--paper-faithful", "--hidden", "32")
    cfg = config_from_args(args)
    for key, value in PAPER_FAITHFUL.items():
        assert getattr(cfg, key) == value, key
    assert cfg.hidden == 32
    assert given_config_fields(args) >= set(PAPER_FAITHFUL) | {"hidden"}
    default = FFINetConfig()
    assert FFINetConfig.paper_faithful(hidden=16) == dataclasses.replace(default, hidden=16, **PAPER_FAITHFUL)
    # a later flag still overrides the paper's value
    assert config_from_args(parse("--paper-faithful", "--interaction-residual", "true")).interaction_residual


@pytest.mark.parametrize("field,value", [("cls_loss", "hinge"), ("position_scale", 0.0), ("rel_pos_scale", -1.0),
                                         ("endpoint_scale", float("nan")), ("joint_weight", -0.5),
                                         ("actor_channels", (16, 0, 32)), ("actor_channels", ())])
def test_bad_values_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        FFINetConfig(**{field: value})


def test_scene_key_follows_the_lane_neighbour_filter():
    assert FFINetConfig().scene_key() != FFINetConfig(lane_neighbor_filter=False).scene_key()
    assert FFINetConfig().scene_key() == FFINetConfig(interaction_residual=False).scene_key()


def test_a_checkpoint_config_from_before_a_field_existed_keeps_its_model():
    from ffinet_pyg import FFINet

    old = {k: v for k, v in FFINetConfig.paper_faithful(hidden=16).to_dict().items()
           if k not in PAPER_FAITHFUL and not k.startswith("lane_neighbor") and k not in ("cls_temperature", "actor_channels")}
    cfg = FFINetConfig.from_dict(old, legacy=True)
    assert cfg.lane_neighbor_filter is False and cfg.interaction_residual is False
    assert cfg.actor_channels == (32, 64, 128)                             # ActorNet's, whatever the hidden size
    assert FFINet(cfg).num_parameters() == FFINet(FFINetConfig.paper_faithful(hidden=16)).num_parameters()
    assert FFINetConfig.from_dict(old).interaction_residual is True       # a config file: today's defaults


def test_declared_torch_floor_has_what_the_code_calls():
    """pyproject's torch floor is no older than the APIs the package calls (torch.get_autocast_dtype
    and fused CPU Adam came with torch 2.4)."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
    floor = re.search(r'"torch>=(\d+)\.(\d+)', text)
    assert floor is not None, "pyproject.toml declares no torch floor"
    assert (int(floor.group(1)), int(floor.group(2))) >= (2, 4)
    import torch

    assert hasattr(torch, "get_autocast_dtype")


def test_a_list_of_names_may_be_given_empty_on_the_command_line():
    assert config_from_args(parse()).off_lane_types == ("pedestrian",)
    assert config_from_args(parse("--off-lane-types")).off_lane_types == ()
    assert config_from_args(parse("--off-lane-types", "pedestrian", "cyclist")).off_lane_types == ("pedestrian", "cyclist")
    with pytest.raises(ValueError, match="a list of strings"):
        FFINetConfig.from_dict({"off_lane_types": [1]})
