"""Firmware's parameter files, read by the project's one reader (`canbench.plant.config_file`)
through the runtime, firmware's one seam to the world."""

from canbench.plant.config_file import ConfigError, ConfigFile, require_positive

__all__ = ["ConfigError", "ConfigFile", "require_positive"]
