"""Procedural interiors, generator ``v3``: scene id ``procedural:v3/<seed>``, plain interiors, the look of the
scenes a user brings rather than of a designed apartment (v1 and v2 stay as they were, byte for byte).

A floor plan extruded by the ROS map loader (``meshio.load_ros_map``) has one wallpaper on every wall, bare walls,
no furniture and flat light; an untextured asset (habitat's test stage, a CAD model) is grey or a few base
colours; a real office has the same paint on every wall. The goal detector trained on v1 and v2, where every
room has its own surfaces, reads such views as alike: on the artist-made room and the Willow floor plan half and
a quarter of the views without the goal pass T = 0.5 (docs/generalization.md). v3 draws v2's layouts (apartments,
open plans, offices, halls) and restyles each scene with one ``Look``:

- **floorplan** (35%): no furniture, pictures, windows or door leaves; one wall, one floor and one ceiling
  surface for the whole building (any of v2's families); flat light as the map loader's (ambient 0.4-0.65, a
  directional light of 0.3-0.6 from a random direction, no room lights);
- **uniform** (35%): v2's furnished interior with one set of room surfaces for every room, v2's light;
- **untextured** (30%): v2's furnished interior whose every material is a flat colour (its texture's mean,
  pulled towards grey by 40-100%, with a little noise), v2's light.

Validity is v1's (``procedural.first_valid``); a failed attempt is redrawn from ``SeedSequence([SALT, seed,
attempt])``, the look with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import procedural_v2
from .procedural import first_valid
from .scene import Lighting, Room, Scene

GENERATOR_VERSION = "v3"
LOOKS = {"floorplan": 0.35, "uniform": 0.35, "untextured": 0.30}
"""The looks and their odds (module docstring)."""


@dataclass(frozen=True)
class Look:
    """How one v3 scene restyles v2's machinery (module docstring); ``draw`` picks one per attempt."""

    SALT = 0x3B1A7E5
    VERSION = GENERATOR_VERSION

    kind: str

    @classmethod
    def draw(cls, rng: np.random.Generator) -> Look:
        names = list(LOOKS)
        return cls(names[int(rng.choice(len(names), p=np.array(list(LOOKS.values())) / sum(LOOKS.values())))])

    @property
    def shared_surfaces(self) -> bool:
        return self.kind in ("floorplan", "uniform")

    @property
    def furnished(self) -> bool:
        return self.kind != "floorplan"

    def lighting(self, rng: np.random.Generator, rooms: list[Room], wall_h: float) -> Lighting:
        if self.kind != "floorplan":
            return procedural_v2._lighting(rng, rooms, wall_h)
        direction = (rng.uniform(-1, 1), rng.uniform(0.3, 1.0), rng.uniform(-1, 1))
        return Lighting(
            ambient=float(rng.uniform(0.4, 0.65)),
            directional=tuple(float(v) for v in direction),
            directional_strength=float(rng.uniform(0.3, 0.6)),
        )

    def finish(self, rng: np.random.Generator, scene: Scene) -> None:
        """After the build: no room lights for a floor plan; flat colours for an untextured scene."""
        if self.kind == "floorplan":
            scene.tri_light = np.full_like(scene.tri_light, -1)
        elif self.kind == "untextured":
            grey_pull = rng.uniform(0.4, 1.0)
            grey = rng.uniform(0.45, 0.8)
            for m in scene.materials:
                mean = m.texture.reshape(-1, 3).astype(np.float32).mean(0) / 255.0
                c = (1 - grey_pull) * mean + grey_pull * grey * rng.uniform(0.85, 1.15)
                h, w = m.texture.shape[:2]
                flat = c[None, None, :] * (1 + rng.normal(0, 0.015, (h, w, 1)))
                m.texture = np.clip(flat * 255, 0, 255).astype(np.uint8)


def build_apartment(seed: int, attempt: int = 0) -> Scene:
    """One generation attempt (no validity check): v2's ``build_apartment`` with a ``Look``."""
    return procedural_v2.build_apartment(seed, attempt, looks=Look)


def generate(seed: int) -> Scene:
    """The plain interior for ``seed``: the first attempt whose rooms are all reachable (v1's rule)."""
    return first_valid(build_apartment, seed, GENERATOR_VERSION)
