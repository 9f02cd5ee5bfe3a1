"""How a run looks: the colours and sizes that `render` draws with and the browser viewer
receives in its hello message, in a module of their own so that the viewer loads no
plotting library to send them."""

from __future__ import annotations

from typing import Any

__all__ = ["STYLE"]

STYLE: dict[str, Any] = {
    "background": "#f6f4ee",
    "wall": "#3d3d3d",
    "nest": "#c0392b",
    "food": "#27ae60",
    "robot_foraging": "#2471a3",
    "robot_ferrying": "#e67e22",
    "robot_edge": "#1b1b1b",
    "heading_length": 1.8,  # the heading tick, in robot radii from the centre
    "pellet_radius": 0.32,  # a carried pellet, in robot radii: small, so the body's colour reads
    "beacon_deployed": "#34495e",
    "beacon_inactive": "#8e9aa0",
    "beacon_disused": "#b3bac1",  # a deployed beacon nobody updated lately: faded
    "beacon_locked": "#d4ac0d",
    "edge": "#7f8c8d",
    "heat": {"foraging": "#27ae60", "ferrying": "#c0392b", "wandering": "#8e44ad"},
    "edge_alpha": 0.45,
    "heat_alpha": 0.55,
    "heat_sigma": 0.2,  # kernel width as a fraction of beacon range
}
"""Colours and sizes of the picture, shared with the browser viewer."""
