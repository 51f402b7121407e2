"""``vpr_node``'s ROS parameters: one typed, described parameter per settings field.

Each field of :class:`~fe_fusion_vpr_ros.pipeline.PipelineConfig` and ``NodeConfig``
(made by :func:`fe_fusion_vpr_ros.settings.setting`) becomes a parameter with its
description, its range (rqt shows a slider) and its read-only flag; a value of the wrong
type or outside the range is a :class:`~fe_fusion_vpr_ros.errors.ConfigError` naming the
parameter, fatal at start-up. While the node runs, only the pipeline's dynamic settings
change, validated by the pipeline itself (:meth:`LoopClosurePipeline.reconfigure`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node

from fe_fusion_vpr_ros.errors import ConfigError
from fe_fusion_vpr_ros.pipeline import LoopClosurePipeline, PipelineConfig

__all__ = ['apply_parameter_changes', 'declare_config', 'parameter_descriptor']

_Config = TypeVar('_Config')


def parameter_descriptor(item: dataclasses.Field) -> ParameterDescriptor:
    """The descriptor of one settings field: its description, range and read-only flag."""
    descriptor = ParameterDescriptor(description=item.metadata['description'], read_only=not item.metadata['dynamic'])
    bounds = item.metadata.get('range')
    if isinstance(item.default, float):
        # `-p exclude_recent_s:=30` is an integer to ROS: accept it (the config makes it a float).
        descriptor.dynamic_typing = True
        if bounds:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(bounds[0]), to_value=float(bounds[1]), step=0.0)]
    elif isinstance(item.default, int) and not isinstance(item.default, bool) and bounds:
        descriptor.integer_range = [IntegerRange(from_value=int(bounds[0]), to_value=int(bounds[1]), step=1)]
    return descriptor


def declare_config(node: Node, cls: type[_Config]) -> _Config:
    """Declare one parameter per field of the settings dataclass ``cls`` on ``node``; the config they give.

    Raises :class:`ConfigError` naming the parameter when a value has the wrong type or is
    outside its range (rclpy's own exceptions say neither what was expected nor how to fix it).
    """
    values = {}
    for item in dataclasses.fields(cls):
        try:
            values[item.name] = node.declare_parameter(item.name, item.default, parameter_descriptor(item)).value
        except InvalidParameterTypeException as err:
            msg = f'parameter {item.name}: expected {type(item.default).__name__} (e.g. {item.default!r}): {err}'
            raise ConfigError(msg) from err
        except InvalidParameterValueException as err:  # outside its range
            bounds = item.metadata.get('range')
            msg = f'parameter {item.name}: expected a value in [{bounds[0]:g}, {bounds[1]:g}]: {err}'
            raise ConfigError(msg) from err
    return cls(**values)


def apply_parameter_changes(pipeline: LoopClosurePipeline, parameters: Sequence[Any]) -> SetParametersResult:
    """The set-parameters callback: the pipeline's settings among ``parameters`` applied, or all refused.

    Only the pipeline's settings are ours to check; rclpy's own (``qos_overrides.*``,
    ``use_sim_time``) and the node's read-only wiring are declared and guarded by rclpy.
    """
    ours = {p.name: p.value for p in parameters if p.name in PipelineConfig.__dataclass_fields__}
    try:
        pipeline.reconfigure(**ours)
    except Exception as err:  # refuse the change, whatever went wrong; the node goes on
        return SetParametersResult(successful=False, reason=str(err))
    return SetParametersResult(successful=True)
