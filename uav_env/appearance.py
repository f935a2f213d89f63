"""The appearance randomisation table (lighting and colours, each a default, min and max) and its sampler."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Param:
    """One randomised appearance parameter: used value is ``default`` or uniform in [low, high]."""

    default: float
    low: float
    high: float
    doc: str


APPEARANCE_TABLE: dict[str, Param] = {
    "light_azimuth_deg": Param(45.0, 0.0, 360.0, "direction of the light around the vertical axis"),
    "light_elevation_deg": Param(60.0, 20.0, 85.0, "elevation of the light above the floor plane"),
    "light_r": Param(1.0, 0.75, 1.0, "light colour, red"),
    "light_g": Param(1.0, 0.75, 1.0, "light colour, green"),
    "light_b": Param(1.0, 0.75, 1.0, "light colour, blue"),
    "ambient": Param(0.6, 0.35, 0.8, "ambient coefficient"),
    "diffuse": Param(0.35, 0.15, 0.6, "diffuse coefficient"),
    "specular": Param(0.05, 0.0, 0.3, "specular coefficient"),
    "obstacle_hue": Param(-1.0, 0.0, 1.0, "hue of each obstacle (default -1: fixed colour per kind)"),
    "obstacle_saturation": Param(0.7, 0.3, 0.9, "saturation of each obstacle"),
    "obstacle_value": Param(0.8, 0.35, 0.95, "brightness of each obstacle"),
    "wall_gray": Param(0.8, 0.55, 0.95, "grey level of the walls"),
    "wall_tint": Param(0.0, -0.08, 0.08, "warm/cold tint of the walls (red minus blue)"),
    "floor_gray": Param(0.55, 0.3, 0.8, "grey level multiplying the floor texture"),
    "ceiling_gray": Param(0.9, 0.6, 1.0, "grey level of the ceiling"),
    "floor_texture": Param(0.0, 0.0, 2.0, "floor texture index (integer; 0 grid, 1 checker, 2 plain)"),
    "wall_texture": Param(2.0, 0.0, 2.0, "wall texture index (integer; 0 grid, 1 checker, 2 plain)"),
}
INTEGER_PARAMS = ("floor_texture", "wall_texture")
PER_OBSTACLE = ("obstacle_hue", "obstacle_saturation", "obstacle_value")

# Fixed hues per kind when randomisation is off.
KIND_HUES: dict[str, float] = {"pillar": 0.0, "column": 0.6, "panel": 0.14, "hanging": 0.08, "crate": 0.78}


def sample_appearance(rng: np.random.Generator, n_obstacles: int, randomize: bool) -> dict[str, np.ndarray | float]:
    """Draw one episode's appearance from :data:`APPEARANCE_TABLE`.

    :param rng: the env's ``np_random``.
    :param n_obstacles: how many per-obstacle values to draw.
    :param randomize: ``False`` returns all defaults (no random numbers are consumed).
    :return: parameter name -> float (or ``(n_obstacles,)`` array for per-obstacle parameters).
    """
    out: dict[str, np.ndarray | float] = {}
    for name, p in APPEARANCE_TABLE.items():
        n = n_obstacles if name in PER_OBSTACLE else None
        if not randomize:
            out[name] = np.full(n, p.default) if n is not None else p.default
        elif name in INTEGER_PARAMS:
            out[name] = float(rng.integers(int(p.low), int(p.high) + 1))
        else:
            v = rng.uniform(p.low, p.high, size=n)
            out[name] = v if n is not None else float(v)
    return out
