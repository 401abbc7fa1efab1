"""docs/figures/world-generators.png: the agent's views of the training world's four generators beside the scenes it
is judged on outside it: a row of v1 apartments, four rows of v2 interiors, three of v3's plain ones and two of
v4's scanned floor plans (one scene each, its layout style and v3's look in the title), a row of the Willow floor
plan (tests/data/willow.yaml)
and a row of the habitat test stage (tests/data/simple_room.glb, Z-up). Each view looks along the longest
open direction from a random navigable point. Usage: .venv/bin/python scripts/world_figure.py [OUT.png]"""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ans_debit.sim.render import Renderer
from ans_debit.sim.scenes import load_scene
from mapping.frames import Pose2D


def views(scene, n: int, seed: int) -> list:
    """``n`` views that look far: from random navigable points, the yaw with the largest median depth."""
    r = Renderer(scene)
    rng = np.random.default_rng(seed)
    out = []
    for x, z in scene.navgrid.sample_navigable(rng, n):
        yaws = np.linspace(-np.pi, np.pi, 12, endpoint=False)
        best = max(yaws, key=lambda a: float(np.median(r.render(Pose2D(float(x), float(z), float(a))).depth)))
        out.append(r.render(Pose2D(float(x), float(z), float(best))).rgb)
    return out


def main(out: str = "docs/figures/world-generators.png") -> None:
    rows = [
        ("v1 (val apartments)", [load_scene(f"procedural:v1/{s}") for s in (10000, 10003, 10006, 10009)], 1),
        ("v2", [load_scene("procedural:v2/1")], 4),
        ("v2", [load_scene("procedural:v2/9")], 4),
        ("v2", [load_scene("procedural:v2/23")], 4),
        ("v2", [load_scene("procedural:v2/4")], 4),
        ("v3", [load_scene("procedural:v3/2")], 4),
        ("v3", [load_scene("procedural:v3/4")], 4),
        ("v3", [load_scene("procedural:v3/8")], 4),
        ("v4", [load_scene("procedural:v4/1")], 4),
        ("v4", [load_scene("procedural:v4/2")], 4),
        ("Willow floor plan", [load_scene("tests/data/willow.yaml")], 4),
        ("artist-made room", [load_scene("tests/data/simple_room.glb", up="z")], 4),
    ]
    fig, ax = plt.subplots(len(rows), 4, figsize=(11, 2.9 * len(rows)))
    for i, (name, scenes, per) in enumerate(rows):
        imgs, titles = [], []
        for k, sc in enumerate(scenes):
            style = ", ".join(str(sc.meta[k]) for k in ("style", "look") if sc.meta.get(k))
            for img in views(sc, per, 100 * i + k):
                imgs.append(img)
                titles.append(f"{name}: {sc.scene_id.split('/')[-1]}" + (f" ({style})" if style else ""))
        for j in range(4):
            ax[i, j].imshow(imgs[j], interpolation="nearest")
            ax[i, j].set_title(titles[j], fontsize=8)
            ax[i, j].axis("off")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:])
