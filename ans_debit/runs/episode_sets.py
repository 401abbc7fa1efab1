"""Episode sets for runs: where they come from, the stratified order a prefix is taken in, content hashes.

Stratified order. ``--episodes N`` takes the first N episodes of the set in this order: each next episode
comes from the difficulty bin with the fewest episodes taken so far (bins in the order easy, medium, hard,
extra, then any others by name) and, within that bin, from the scene with the fewest episodes taken so
far (scenes in order of first appearance); within a (bin, scene) pair the file order is kept. So 6 val
episodes are 2 easy, 2 medium and 2 hard ones from 6 different scenes, and the whole set is a
permutation of the file.

Hashes. ``set_sha256`` is the SHA-256 of the canonical JSON (sorted keys, no spaces) of every episode of
the set in file order, in the habitat form ``Episode.to_habitat`` writes; ``selected_sha256`` the same
over the selected episodes in run order. They identify the content, whatever the path.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter

import numpy as np

from ..sim.episodes import DIFFICULTY_BINS, Episode


def content_sha256(episodes: list[Episode]) -> str:
    h = hashlib.sha256()
    for e in episodes:
        h.update(json.dumps(e.to_habitat(), sort_keys=True, separators=(",", ":")).encode())
        h.update(b"\n")
    return h.hexdigest()


def stratified_order(episodes: list[Episode]) -> list[Episode]:
    """The set in stratified order (module docstring)."""
    known = list(DIFFICULTY_BINS)
    bins = sorted({e.difficulty for e in episodes}, key=lambda b: (known.index(b) if b in known else len(known), b))
    scene_rank: dict[str, int] = {}
    for e in episodes:
        scene_rank.setdefault(e.scene_id, len(scene_rank))
    queues: dict[str, dict[str, list[Episode]]] = {b: {} for b in bins}
    for e in episodes:
        queues[e.difficulty].setdefault(e.scene_id, []).append(e)
    for b in bins:
        for q in queues[b].values():
            q.reverse()  # pop() from the end takes file order
    taken_bin: Counter = Counter()
    taken_scene: Counter = Counter()
    out: list[Episode] = []
    while len(out) < len(episodes):
        b = min((x for x in bins if queues[x]), key=lambda x: (taken_bin[x], bins.index(x)))
        s = min(queues[b], key=lambda x: (taken_scene[x], scene_rank[x]))
        out.append(queues[b][s].pop())
        if not queues[b][s]:
            del queues[b][s]
        taken_bin[b] += 1
        taken_scene[s] += 1
    return out


def train_episodes(n: int, seed: int, task: str = "imagenav", per_scene: int = 10) -> list[Episode]:
    """``n`` episodes drawn on the fly in training apartments (seeded: scene seeds and episodes)."""
    from ..sim.episodes import generate_episodes, generate_instance_episodes
    from ..sim.render import Renderer
    from ..sim.scenes import TRAIN_SEED_RANGE, load_scene

    rng = np.random.default_rng(np.random.SeedSequence([0x7A1, int(seed)]))
    gen = generate_instance_episodes if task == "instance_imagenav" else generate_episodes
    out: list[Episode] = []
    while len(out) < n:
        s = int(rng.integers(*TRAIN_SEED_RANGE))
        scene = load_scene(f"procedural:v1/{s}")
        k = min(per_scene, n - len(out))
        out += gen(scene, k, int(rng.integers(2**31)), renderer=Renderer(scene), id_prefix=f"train-{s}-")
    return out
