"""Scenarios: the TOML files shipped with pspm and the config loader/validator.

May import: pspm.schema, pspm.core, pspm.dynamics, pspm.network (for the registries of names),
pspm.coupling (the methods' registry: their config tables and checks).
"""
from pspm.scenarios.config import (
    SCHEMA,
    ConfigError,
    defaults,
    get,
    parse_override,
    resolve,
    scenario_names,
    scenario_path,
    validate,
)

__all__ = ["SCHEMA", "ConfigError", "defaults", "get", "parse_override", "resolve", "scenario_names",
           "scenario_path", "validate"]
