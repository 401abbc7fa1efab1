"""docs/figures/mipmaps-112.png: the agent's 112 x 112 views of a val apartment without and with mipmaps
(``env.mipmaps``), and each one's change under a 1 cm step (the shimmer of nearest-texel sampling), with
the per-view mean change in the titles. Usage: .venv/bin/python scripts/mipmap_figure.py [OUT.png]"""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ans_debit.sim.render import Renderer
from ans_debit.sim.scenes import load_scene
from mapping.frames import Pose2D


def main(out: str = "docs/figures/mipmaps-112.png") -> None:
    scene = load_scene("procedural:v1/10000")
    rs = {"nearest texel (default)": Renderer(scene), "mipmaps (env.mipmaps=true)": Renderer(scene, mipmaps=True)}
    rng = np.random.default_rng(4)
    poses = []
    for p in scene.navgrid.sample_navigable(rng, 200):  # views that see far: the median depth above 2 m
        pose = Pose2D(float(p[0]), float(p[1]), float(rng.uniform(-np.pi, np.pi)))
        if float(np.median(rs["nearest texel (default)"].render(pose).depth)) > 2.0:
            poses.append(pose)
        if len(poses) == 4:
            break
    assert len(poses) == 4, "fewer than 4 far-seeing views found"
    fig, ax = plt.subplots(4, 4, figsize=(12, 12.6))
    for row, (name, r) in enumerate(rs.items()):
        for k, pose in enumerate(poses):
            a = r.render(pose).rgb
            b = r.render(Pose2D(pose.x + 0.01, pose.z + 0.01, pose.yaw + 0.003)).rgb
            change = np.abs(a.astype(float) - b).mean(-1)
            ax[2 * row, k].imshow(a, interpolation="nearest")
            ax[2 * row, k].set_title(f"{name}\nview {k}", fontsize=9)
            ax[2 * row + 1, k].imshow(change, cmap="magma", vmin=0, vmax=60, interpolation="nearest")
            ax[2 * row + 1, k].set_title(f"change under a 1 cm step: mean {change.mean():.2f}", fontsize=9)
            print(f"{name}, view {k}: mean change {change.mean():.2f}")
    for a in ax.flat:
        a.set_axis_off()
    fig.suptitle("procedural:v1/10000, 112 x 112 (the agent's camera): without and with mipmaps", fontsize=11)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:])
