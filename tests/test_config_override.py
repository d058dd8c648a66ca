"""warploco.config.apply_override: dotted PATH=VALUE assignments on a preset's TrainCfg (experiments/gpu_train.py
--set), converted like from_dict, with errors that name the path."""

import pytest

from warploco.config import RewardKind, apply_override
from warploco.rl import presets


def test_override_sets_typed_fields_anywhere_in_the_tree():
    cfg = presets.get_preset("paper2")
    assert apply_override(cfg, "env.commands.pure_backward_prob=0.3") == ("env.commands.pure_backward_prob", 0.3)
    assert cfg.env.commands.pure_backward_prob == 0.3
    apply_override(cfg, "env.commands.lin_vel_x=[-0.6, 1.0]")
    assert cfg.env.commands.lin_vel_x == (-0.6, 1.0)  # a list becomes the field's tuple
    apply_override(cfg, "env.rewards.lin_vel.kind=l2")  # a bare word is a string; the enum takes its value
    assert cfg.env.rewards.lin_vel.kind is RewardKind.L2
    apply_override(cfg, "runner.algorithm.learning_rate=1e-4")
    assert cfg.runner.algorithm.learning_rate == 1e-4
    apply_override(cfg, "num_envs=4096")
    assert cfg.num_envs == 4096 and isinstance(cfg.num_envs, int)
    apply_override(cfg, "env.domain_rand.push_heading_angle=null")
    assert cfg.env.domain_rand.push_heading_angle is None
    cfg.env.validate()
    assert presets.get_preset("paper2").env.commands.pure_backward_prob == 0.15  # the preset itself is untouched


@pytest.mark.parametrize(
    "bad, match",
    [
        ("env.commands.pure_backwards_prob=0.3", r"unknown name 'pure_backwards_prob' in env\.commands"),
        ("env.commands=1", "a config section"),
        ("num_envs.x=1", "num_envs is not a config section"),
        ("env.commands.pure_backward_prob=fast", "expected a number"),
        ("num_envs=2.5", "expected an integer"),
        ("env.commands.lin_vel_x=[1]", "expected 2 values"),
        ("pure_backward_prob", "expected PATH=VALUE"),
    ],
)
def test_bad_overrides_name_the_path(bad, match):
    with pytest.raises(ValueError, match=match):
        apply_override(presets.get_preset("paper2"), bad)
