"""Simulated drives written as bags once per set of parameters, then shared read-only.

Rendering a drive is the slow part of many tests (seconds per simulated second), and
several test modules drive the same world with the same settings. :class:`SimulatedDrives`
renders each distinct (world, condition, traverse, route, format, encoding, simulation
settings) once into a folder of its own and hands the same :class:`SimulatedDrive` to every
later request. A drive is fully determined by those parameters (``fe_fusion_vpr_ros.sim``
is seeded), so a shared bag holds exactly the bytes a test rendering its own would.

Users must treat the bag as read-only: copy it before damaging or extending it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fe_fusion_vpr_ros.sim import SimulationConfig, TraverseRecord, TraverseSimulation, write_traverse_bag

__all__ = ['SimulatedDrive', 'SimulatedDrives']


@dataclass(frozen=True)
class SimulatedDrive:
    """A rendered drive: the bag, what the writer counted, and the image stamps in order."""

    record: TraverseRecord
    stamps_ns: tuple[int, ...]

    @property
    def bag(self) -> Path:
        return self.record.bag


class SimulatedDrives:
    """Renders drives into ``folder`` on first request and returns the cached one afterwards."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self._drives: dict[tuple[Any, ...], SimulatedDrive] = {}

    def __call__(self, world_seed: int, condition: str = 'daytime', traverse_seed: int = 1, *,
                 route_length: float = 60.0, fmt: str = 'mcap', event_encoding: str = 'dvs',
                 **config: Any) -> SimulatedDrive:
        """The drive of these parameters; ``config`` holds :class:`SimulationConfig` fields."""
        settings = dataclasses.replace(SimulationConfig(), **config)
        key = (world_seed, condition, traverse_seed, float(route_length), fmt, event_encoding, settings)
        if key not in self._drives:
            stamps: list[int] = []
            simulation = TraverseSimulation(world_seed, condition, traverse_seed, route_length=route_length,
                                            config=settings)
            out = self.folder / f'drive{len(self._drives)}'
            record = write_traverse_bag(simulation, out, fmt=fmt, event_encoding=event_encoding,
                                        on_frame=lambda frame: stamps.append(frame.stamp_ns))
            self._drives[key] = SimulatedDrive(record, tuple(stamps))
        return self._drives[key]
