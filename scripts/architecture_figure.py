"""docs/figures/architecture.png: the wings of docs/ARCHITECTURE.md by rank, each with its modules, and an arrow
for every pair of wings one imports from the other (read from the source by ``ans_debit.tools.layout``, so the
figure is redrawn from the code, not by hand).

    .venv/bin/python scripts/architecture_figure.py [OUT.png]
"""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

from ans_debit.tools.layout import ROOT, WINGS, imports_of, modules_of, wing_of  # noqa: E402

ROLE = {
    "ans_debit.cli": "the ans-debit command",
    "ans_debit.tools": "benchmarks, the layering",
    "ans_debit.runs": "run, judge, sweep the navigator",
    "ans_debit.training": "train the learned parts",
    "ans_debit.agent": "the navigator and its plug-ins",
    "viz": "rerun recordings, figures",
    "ans_debit.sim": "the embedded world",
    "ans_debit.base": "errors, pools, run directories",
    "mapping": "maps, learned mapper, pose",
    "perception": "DEBiT, matching",
    "planning": "FMM planner, frontiers",
}
COLOUR = {
    0: "#dbe9f6",
    1: "#dbe9f6",
    2: "#eeeeee",
    3: "#e3f1dc",
    4: "#fbe8cf",
    5: "#f6dada",
    6: "#ece0f3",
    7: "#ece0f3",
}


def main(out: Path) -> None:
    mods = modules_of(ROOT)
    members: dict[str, list[str]] = defaultdict(list)
    edges: dict[tuple[str, str], int] = defaultdict(int)
    for m, f in mods.items():
        w = wing_of(m)
        if w is None:
            continue
        members[w].append(m[len(w) + 1 :] or "(package)")
        for i in imports_of(f, m, type_checking=True):
            wi = wing_of(i)
            if i in mods and wi is not None and wi != w:
                edges[(w, wi)] += 1
    ranks = sorted(set(WINGS.values()), reverse=True)
    rows = {r: [w for w in WINGS if WINGS[w] == r] for r in ranks}
    fig, ax = plt.subplots(figsize=(13, 11))
    box_w, box_h, gap_y = 5.6, 1.05, 0.55
    pos = {}
    for k, r in enumerate(ranks):
        y = -(k * (box_h + gap_y))
        ws = rows[r]
        for j, w in enumerate(ws):
            x = (j - (len(ws) - 1) / 2) * (box_w + 0.8)
            pos[w] = (x, y)
            ax.add_patch(
                FancyBboxPatch(
                    (x - box_w / 2, y - box_h / 2),
                    box_w,
                    box_h,
                    boxstyle="round,pad=0.04",
                    fc=COLOUR.get(r, "#ffffff"),
                    ec="#555555",
                    lw=1.0,
                    zorder=2,
                )
            )
            names = sorted(n for n in members[w] if n != "(package)")
            label = ", ".join(n.split(".")[-1] for n in names)
            lines, line = [], ""
            for part in label.split(", "):
                if len(line) + len(part) > 70:
                    lines.append(line.rstrip(", "))
                    line = ""
                line += part + ", "
            lines.append(line.rstrip(", "))
            ax.text(
                x,
                y + 0.3,
                f"{w.replace('ans_debit.', 'ans_debit/')}/  ({ROLE.get(w, '')})",
                ha="center",
                va="center",
                fontsize=9.5,
                weight="bold",
                zorder=3,
            )
            ax.text(x, y - 0.12, "\n".join(lines), ha="center", va="center", fontsize=6.8, color="#333333", zorder=3)
    for (a, b), n in sorted(edges.items()):
        (xa, ya), (xb, yb) = pos[a], pos[b]
        same_row = abs(ya - yb) < 1e-6
        start = (xa, ya - box_h / 2) if not same_row else (xa + box_w / 2 * (1 if xb > xa else -1), ya)
        end = (xb, yb + box_h / 2) if not same_row else (xb - box_w / 2 * (1 if xb > xa else -1), yb)
        ax.add_patch(
            FancyArrowPatch(
                start,
                end,
                arrowstyle="-|>",
                mutation_scale=9,
                lw=0.4 + 0.12 * min(n, 12),
                color="#c0392b" if same_row else "#4a6fa5",
                alpha=0.55,
                zorder=1,
                connectionstyle="arc3,rad=0.06",
            )
        )
    xs = [p[0] for p in pos.values()]
    ys = [p[1] for p in pos.values()]
    ax.set_xlim(min(xs) - box_w / 2 - 0.5, max(xs) + box_w / 2 + 0.5)
    ax.set_ylim(min(ys) - box_h, max(ys) + box_h)
    ax.set_axis_off()
    ax.set_title(
        "ans-debit: the wings and their imports (an arrow: the upper wing imports the lower; its width "
        "grows with the modules importing)",
        fontsize=10,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    print(out)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "figures" / "architecture.png")
