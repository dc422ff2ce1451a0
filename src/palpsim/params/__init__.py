"""Typed parameter sets, presets, TOML load/save and validation."""

from ._base import ParameterError
from .io import dumps_config, from_dict, load_config, loads_config, preset, save_config
from .sets import (
    CONTACT_MODELS,
    PLANT_INTEGRATORS,
    RENDERING_METHODS,
    BreastModelParams,
    ControllerParams,
    CylinderParams,
    DacParams,
    DeviceConfig,
    MechanicsParams,
    OperatorParams,
    PneumaticParams,
    RenderingParams,
    SensorParams,
    ValveParams,
    free_platform,
    in_series,
    three_axis,
)

__all__ = [
    "BreastModelParams", "CONTACT_MODELS", "ParameterError", "ControllerParams",
    "CylinderParams", "DacParams", "DeviceConfig",
    "MechanicsParams", "OperatorParams", "PLANT_INTEGRATORS", "PneumaticParams",
    "RENDERING_METHODS",
    "RenderingParams", "SensorParams", "ValveParams",
    "dumps_config", "free_platform", "from_dict", "load_config", "loads_config", "preset",
    "save_config", "in_series", "three_axis",
]
