"""Resuming checks the checkpoint's config against the run's, field by field."""

import pytest

from guide.config import to_dict
from guide.config.rl import TrainConfig
from guide.rl.checkpoint import CheckpointError, check_config


def test_a_field_added_since_the_checkpoint_is_no_difference_at_its_default():
    run = to_dict(TrainConfig())
    saved = to_dict(TrainConfig())
    del saved["dagger"]["beta_time_fraction"]  # the checkpoint predates the field
    check_config(saved, run)
    run["dagger"]["beta_time_fraction"] = 0.5  # ... but a new value is a different run
    with pytest.raises(CheckpointError, match="dagger.beta_time_fraction: missing in checkpoint"):
        check_config(saved, run)


def test_a_changed_field_is_named():
    run, saved = to_dict(TrainConfig()), to_dict(TrainConfig())
    run["env"]["depth_backend"] = "torch"
    saved["env"]["depth_backend"] = "extrusion"
    with pytest.raises(CheckpointError, match="env.depth_backend: checkpoint 'extrusion' != run"):
        check_config(saved, run)
