"""Frozen dataclass configs for every part of guide, and their named presets.

One module per part (terrain, sensors, robot, env, networks, rl, eval); :mod:`guide.config.base`
holds the preset / override / serialisation helpers. This package imports nothing else of guide.
"""

from guide.config.base import ConfigError, from_dict, override, select, to_dict

__all__ = ["ConfigError", "from_dict", "override", "select", "to_dict"]
