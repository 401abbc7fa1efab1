"""Write the shipped mapper's model card (markdown) from its exported JSON and ``eval mapper --json`` outputs.

    python scripts/mapper_card.py mapping/weights/mapper.safetensors \
        --val "depth network (shipped)=V/depth.json" "ANS mapper=V/ans.json" \
        --test "depth network (shipped)=T/depth.json" "ANS mapper=T/ans.json" \
        --notes notes.md --out mapping/weights/MODEL_CARD.md

Every figure in the card is read from those files; nothing is typed in by hand. The constant row is the
naive reference each ``eval mapper`` output carries (taken from the first file).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _rows(specs: list[str]) -> list[tuple[str, dict]]:
    out = []
    for s in specs:
        name, _, path = s.rpartition("=")
        out.append((name, json.loads(Path(path).read_text())))
    return out


COLS = ("obstacle_iou", "obstacle_f1", "explored_iou", "explored_f1", "free_iou", "miou")


LABEL_TITLES = {
    "depth": "the depth projection",
    "visible": "the true occupancy of what the camera sees (visible)",
    "anticipated": "the true occupancy of the field of view (anticipated)",
}


def table(rows: list[tuple[str, dict]], label: str = "depth") -> str:
    """The per-frame table against ``label`` (an ``eval mapper`` output's ``by_label`` entry; files from before
    labels existed hold the depth projection's figures only, at the top level)."""

    def figs(r: dict) -> dict | None:
        if "by_label" in r:
            return r["by_label"].get(label)
        return r if label == "depth" else None

    lines = [
        "| mapper | obstacle IoU | obstacle F1 | explored IoU | explored F1 | free IoU | mIoU (free, obstacle) |",
        "|---|---|---|---|---|---|---|",
    ]
    first = next((figs(r) for _, r in rows if figs(r) is not None), None)
    if first is None:
        return ""
    for name, r in rows + [
        ("constant (majority patch of 2 train apartments)", {"by_label": {label: first["constant"]}})
    ]:
        f = figs(r)
        lines.append(
            f"| {name} | " + (" | ".join(f"{f[k]:.3f}" for k in COLS) if f else " | ".join("n/a" for _ in COLS)) + " |"
        )
    meta = rows[0][1]
    lines.append("")
    lines.append(f"{meta['frames']} frames from {meta['scenes']} {meta['split']} apartments.")
    return "\n".join(lines)


def tables(rows: list[tuple[str, dict]]) -> list[str]:
    out = []
    for label, title in LABEL_TITLES.items():
        t = table(rows, label)
        if t:
            out += [f"Against {title}:", "", t, ""]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint")
    ap.add_argument("--val", nargs="+", required=True)
    ap.add_argument("--test", nargs="+", default=[])
    ap.add_argument("--pose", default=None, help="the shipped pose estimator (its exported .safetensors)")
    ap.add_argument("--notes", default=None, help="markdown appended after the tables")
    ap.add_argument("--title", default="The shipped depth-free mapper", help="the card's heading")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    ck = Path(a.checkpoint)
    doc = json.loads(ck.with_suffix(".json").read_text())
    card, cfg = doc["card"], doc["config"]
    init = card.get("init")
    chosen = card.get("obstacle_threshold_from") == "export"
    h = card["hardware"]
    lines = [
        f"# {a.title}",
        "",
        f"`{ck.name}` ({ck.stat().st_size / 1e6:.1f} MB, {card['dtype']}) with `{ck.with_suffix('.json').name}`: "
        f"design `{cfg['design']}`, encoder width {cfg['width']}, input {cfg['input_px']} px, for a "
        f"{cfg['camera']['width_px']}x{cfg['camera']['height_px']} camera, HFOV {cfg['camera']['hfov_deg']}, "
        f"{cfg['camera']['height_m']} m high (`mapping.learned`). It sees one RGB frame and nothing else.",
        "",
        "## How it was made",
        "",
        "```bash",
        *([f"# the checkpoint it started from (--init), {init['steps']} steps", init["command"]] if init else []),
        card["command"],
        f"ans-debit train export {card['exported_from']} --out {ck} {'--half' if card['dtype'] == 'float16' else ''}"
        + (f" --obstacle-threshold {doc['obstacle_threshold']}" if chosen else ""),
        "```",
        "",
        *(
            [
                f"- started from `{init['path']}` (sha256 {init['sha256'][:16]}...), the checkpoint made by the first "
                f"command ({init['steps']} steps, {init['train_seconds'] / 60:.1f} min of training)"
            ]
            if init
            else []
        ),
        f"- seed {card['seed']}; {card['steps']} steps, {card['examples_seen']:,} training frames (rendered from "
        f"training apartments while it trained); training time {card['train_seconds'] / 60:.1f} min"
        + (f" ({(card['train_seconds'] + init['train_seconds']) / 60:.1f} min with its start's)" if init else ""),
        f"- obstacle level {doc['obstacle_threshold']}" + (" (chosen on val frames at export)" if chosen else ""),
        f"- hardware: {h['cpu']}, {h['cores']} cores, torch {h['torch']}, device {h['device']}",
        f"- stored minus trained output, max abs: {card['stored_vs_trained_max_abs_diff']:.2e}",
        "",
        "## Per-frame figures (`ans-debit eval mapper`)",
        "",
        "### Val (used for the choices)",
        "",
        *tables(_rows(a.val)),
    ]
    if a.test:
        lines += ["### Test (never used for choices)", "", *tables(_rows(a.test))]
    if a.pose:
        pk = Path(a.pose)
        pc = json.loads(pk.with_suffix(".json").read_text())["card"]
        e, ph = pc["final_eval"], pc["hardware"]
        lines += [
            "# The shipped odometry-error estimator",
            "",
            f"`{pk.name}` ({pk.stat().st_size / 1e6:.1f} MB, {pc['dtype']}): ANS's pose estimator "
            "(`mapping.pose_estimator`), the learned half of `--pose corrected`.",
            "",
            "```bash",
            pc["command"],
            f"ans-debit train export {pc['exported_from']} --out {pk} {'--half' if pc['dtype'] == 'float16' else ''}",
            "```",
            "",
            f"- seed {pc['seed']}; {pc['steps']} steps, {pc['examples_seen']:,} training samples (steps of "
            f"simulated trajectories in training apartments); training time {pc['train_seconds'] / 60:.1f} min",
            f"- hardware: {ph['cpu']}, {ph['cores']} cores, torch {ph['torch']}, device {ph['device']}",
            "",
            "Held-out val trajectories (steps of the robot under the LoCoBot noise; RMSE of the odometry's error "
            "per step, raw and after the estimator's correction):",
            "",
            "| | forward (cm) | left (cm) | yaw (deg) |",
            "|---|---|---|---|",
            f"| raw odometry | {e['raw_forward_cm']:.3f} | {e['raw_left_cm']:.3f} | {e['raw_yaw_deg']:.4f} |",
            f"| corrected | {e['rmse_forward_cm']:.3f} | {e['rmse_left_cm']:.3f} | {e['rmse_yaw_deg']:.4f} |",
            "",
        ]
    if a.notes:
        lines += [Path(a.notes).read_text().rstrip(), ""]
    Path(a.out).write_text("\n".join(lines))


if __name__ == "__main__":
    main()
