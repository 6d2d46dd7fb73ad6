"""Typed, validated configuration (pydantic models over safe-loaded YAML)."""

from dpaftg_ctrl.config.cell import CellConfig, cell_model, cell_schema, load_cell_config, parse_cell_config
from dpaftg_ctrl.config.errors import ConfigError, ConfigFault

__all__ = ["CellConfig", "ConfigError", "ConfigFault", "cell_model", "cell_schema", "load_cell_config",
           "parse_cell_config"]
