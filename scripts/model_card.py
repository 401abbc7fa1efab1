"""Write a shipped encoder's model card (markdown) from its exported JSON and ``eval rpev --json`` outputs.

    python scripts/model_card.py perception/weights/debit-n.safetensors \
        --val constant=V/c.json matching=V/m.json "RPEV only=V/r.json" "CroCo + RPEV (shipped)=V/s.json" \
        --test constant=T/c.json ... --out perception/weights/MODEL_CARD.md

Every figure in the card is read from those files; nothing is typed in by hand.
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


def _fmt(x, spec):
    return "-" if x is None else format(x, spec)


def table(rows: list[tuple[str, dict]]) -> str:
    lines = [
        "| predictor | 1 m & 10 deg | 2 m & 20 deg | vis-acc +-0.05 | vis MAE | switch P / R at T = 0.5 | "
        "same-apartment negatives: v > 0.5 |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in rows:
        sw = r["switch"]["0.5"]
        neg = (r.get("same_apartment_negatives") or {}).get("false_positive_rate", {}).get("0.5")
        lines.append(
            f"| {name} | {r['pose_acc_1m10deg']:.1f} | {r['pose_acc_2m20deg']:.1f} | {r['vis_acc']:.1f} | "
            f"{r['vis_mae']:.3f} | {_fmt(sw['precision'], '.2f')} / {_fmt(sw['recall'], '.2f')} | "
            f"{_fmt(neg, '.3f')} |"
        )
    first = rows[0][1]
    lines.append("")
    lines.append(
        f"{first['pairs']} pairs (pair-set hash `{str(first.get('pairs_sha256'))[:8]}...`), pose columns over the "
        f"{first['pose_pairs']} pairs with v* > {first['tau']}; switch: a pair is 'goal visible' when v* >= T."
    )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint")
    ap.add_argument("--val", nargs="+", required=True)
    ap.add_argument("--test", nargs="+", required=True)
    ap.add_argument("--other", nargs="+", default=None, help="pairs from procedural seeds outside every split")
    ap.add_argument("--other-title", default="procedural seeds outside every split")
    ap.add_argument("--notes", default=None, help="a markdown file appended to the card")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    ck = Path(a.checkpoint)
    doc = json.loads(ck.with_suffix(".json").read_text())
    card, cfg = doc["card"], doc["config"]
    hw = next((s["hardware"] for s in reversed(card["stages"]) if s.get("hardware")), None) or {}
    parts = [
        f"# Model card: `{ck.name}`",
        "",
        f"DEBiT variant `{cfg['variant']}` (encoder {cfg['enc_embed_dim']} x {cfg['enc_depth']}, decoder "
        f"{cfg['dec_embed_dim']} x {cfg['dec_depth']}, {cfg['img_size']} px, {cfg['pos_embed']} positions, "
        f"{cfg.get('rpev_head', 'flat')} RPEV head), "
        f"stored as {card['dtype']} ({ck.stat().st_size / 1e6:.1f} MB); largest change of the outputs against "
        f"the float32 weights on random images: "
        + ", ".join(f"{k} {v:.1e}" for k, v in card["stored_vs_trained_max_abs_diff"].items())
        + ".",
        "",
        f"Trained in {len(card['stages'])} stage{'s' if len(card['stages']) != 1 else ''}, "
        f"{card['total_pairs_seen']:,} training pairs seen, "
        f"{card['total_train_seconds'] / 60:.1f} minutes of training in all (each stage's hardware in the table; "
        f"the last: torch {hw.get('torch', '?')}, device {hw.get('device', '?')}). "
        "Training pairs come from procedural training apartments (seeds 0-9,999) only; val and test "
        "apartments are never rendered for training.",
        "",
        "| stage | command (remakes the run) | seed | steps | batch | pairs seen | minutes | hardware | final held-out "
        "figures |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in card["stages"]:
        ev = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in (s.get("final_eval") or {}).items()}
        h = s.get("hardware") or {}
        batch = f"{s['batch_size']} views, groups of {s['group_views']}" if s.get("group_views") else s["batch_size"]
        parts.append(
            f"| {s['task']} | `{s['command']}` | {s['seed']} | {s['steps']} | {batch} | "
            f"{s['pairs_seen']:,} | {s['train_seconds'] / 60:.1f} ({s['train_seconds_from']}) | "
            f"{h.get('cpu', '?')}, {h.get('cores', '?')} cores | `{json.dumps(ev)}` |"
        )
    parts += [
        "",
        "## RPEV metrics on the val pairs (used for choices)",
        "",
        table(_rows(a.val)),
        "",
        "## RPEV metrics on the test pairs (never used for choices)",
        "",
        table(_rows(a.test)),
        "",
    ]
    if a.other:
        parts += [
            f"## RPEV metrics on pairs from {a.other_title} (never used for choices)",
            "",
            table(_rows(a.other)),
            "",
        ]
    if a.notes:
        parts.append(Path(a.notes).read_text().rstrip() + "\n")
    Path(a.out).write_text("\n".join(parts))


if __name__ == "__main__":
    main()
