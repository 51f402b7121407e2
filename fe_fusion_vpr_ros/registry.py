"""Lookup in the package's registries (dicts of decoders, formats, presets, index types).

Every registry answers an unknown key the same way: the package error of its layer,
naming what was asked for and listing the valid keys, so a typo in a CLI flag, a node
parameter or a YAML file is never silently replaced by a default.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypeVar

from fe_fusion_vpr_ros.errors import FeFusionVprError

__all__ = ['lookup']

Value = TypeVar('Value')


def lookup(registry: Mapping[str, Value], key: str, *, what: str,
           error: type[FeFusionVprError] = FeFusionVprError) -> Value:
    """Return ``registry[key]``; an unknown key raises ``error`` listing the valid keys."""
    try:
        return registry[key]
    except (KeyError, TypeError):
        msg = f'unknown {what} {key!r}; expected one of {", ".join(sorted(registry))}'
        raise error(msg) from None
