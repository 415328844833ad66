"""Rig topologies: each turns a (view, light) pair into candidate joint positions and back.

A topology is built from the ``rig`` config section and proposes *candidates* (every
branch of its inverse kinematics, as ``{axis: position}`` dicts, angles in degrees);
:class:`btfrig.rig.kinematics.RigModel` checks limits and picks one. ``forward`` maps
positions to a :class:`btfrig.frames.ShotGeometry`. All three keep the sample's reference
plane centre at the world origin (the positioner's joint axes intersect there). A topology
receives the configured axes (:class:`btfrig.rig.geometry.Axis`), never the model, and imports
only :mod:`btfrig.rig.geometry` and :mod:`.base`: no cycle with :mod:`btfrig.rig.kinematics`.

``reference``  (:mod:`.reference`) fixed lamp, camera on a rail, 3-joint positioner
``koudelka``   (:mod:`.koudelka`)  fixed camera, lamp on a 2-axis arm, pan/tilt positioner
``dome``       (:mod:`.dome`)      fixed cameras and lamps on a hemisphere, selector axes
"""

from __future__ import annotations

from typing import Mapping

from btfrig.errors import ConfigError
from btfrig.rig.geometry import Axis, frame_from_pair, wrap_deg
from btfrig.rig.topologies.base import Topology
from btfrig.rig.topologies.dome import Dome
from btfrig.rig.topologies.koudelka import Koudelka
from btfrig.rig.topologies.reference import Reference

__all__ = ["TOPOLOGIES", "Topology", "make_topology", "frame_from_pair", "wrap_deg"]

#: ``rig.topology`` name -> class.
TOPOLOGIES: dict[str, type[Topology]] = {"reference": Reference, "koudelka": Koudelka, "dome": Dome}


def make_topology(name: str, rig: dict, axes: Mapping[str, Axis]) -> Topology:
    """The topology ``name`` of the ``rig`` section, over its configured ``axes``."""
    if name not in TOPOLOGIES:
        raise ConfigError(f"rig.topology: unknown topology {name!r} (use one of {sorted(TOPOLOGIES)})")
    return TOPOLOGIES[name](rig, axes)
