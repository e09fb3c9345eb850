"""The shipped models (``models/`` at the repository root): slim checkpoints and their cards.

``ship(src, dest, task, ...)`` turns a training checkpoint into the file that ships: the same
checkpoint format (so :func:`hpe_train.checkpoint.load_model` reads it, refusing the other
task), only the model's weights (floating-point tensors stored as float16, halving the size, or
conv / linear weights as int8 with a scale per output channel, a quarter; they load back into
the float32 model), the config, and no optimiser state. Beside it goes
``<name>.json``: the model card's data (sha256 of the file, size, the run's recipe and wall
time, the held-out scores). ``default_model(task)`` is where the demo finds the shipped file.

Run as ``python -m hpe_train.infer.weights ship SRC DEST --task seg|pose [--run RUN] [--eval JSON]
[--weights float16|int8]``;
``python -m hpe_train.infer.weights cards`` writes ``models/README.md`` from the JSON cards.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

import torch

from glovelabel.atomic import atomic_path
from glovelabel.errors import InputError
from hpe_train.checkpoint import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, load_model, read_checkpoint

#: The folder the shipped models live in (repository root / models).
MODELS_DIR = Path(__file__).resolve().parents[2] / "models"
#: The shipped file of each task.
DEFAULT_FILES = {"seg": "handseg-8.pt", "pose": "crossinfomobilenet-128.pt"}


def default_model(task: str) -> Path:
    """Path of the shipped model for ``task`` ("seg" or "pose"); InputError when it is missing."""
    p = MODELS_DIR / DEFAULT_FILES[task]
    if not p.is_file():
        raise InputError(p, "the shipped model is missing (run `make models`, or pass --seg-model / --pose-model)")
    return p


def sha256(path: str | os.PathLike) -> str:
    """Hex sha256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


WEIGHT_DTYPES = ("float16", "int8")


def _int8(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Symmetric per-output-channel int8 of a conv / linear weight: (q int8, scale (out,) fp32)."""
    amax = w.detach().float().reshape(w.shape[0], -1).abs().amax(dim=1).clamp_min(1e-12)
    scale = amax / 127.0
    q = torch.round(w.float() / scale.reshape(-1, *([1] * (w.dim() - 1)))).clamp(-127, 127).to(torch.int8)
    return q, scale


def slim_payload(payload: dict, weights: str = "float16") -> dict:
    """The shipped form of a checkpoint payload: format tags, config, the model weights as
    float16, or (``weights="int8"``) conv and linear weights as int8 with a float32 scale per
    output channel (``quant_scales``) and the rest as float16: a quarter of float32's bytes,
    dequantised by :func:`hpe_train.checkpoint.load_model`."""
    if weights not in WEIGHT_DTYPES:
        raise ValueError(f"weights must be one of {WEIGHT_DTYPES}, got {weights!r}")
    state, scales = {}, {}
    for k, v in payload["model_state"].items():
        if weights == "int8" and v.is_floating_point() and v.dim() >= 2:
            state[k], scales[k] = _int8(v)
        else:
            state[k] = v.half() if v.is_floating_point() else v
    out = {"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION, "config": payload["config"],
           "model_state": state, "epoch": payload.get("epoch"), "weights_dtype": weights}
    if scales:
        out["quant_scales"] = scales
    return out


def ship(src: str | os.PathLike, dest: str | os.PathLike, task: str, run: str | os.PathLike | None = None,
         eval_json: str | os.PathLike | None = None, weights: str = "float16") -> dict:
    """Write the slim copy (``weights``: float16 or int8, see :func:`slim_payload`) of
    checkpoint ``src`` to ``dest`` and the card data to ``dest`` with suffix .json; check the
    copy loads as ``task``. Returns the card dict."""
    load_model(src, task)  # refuses a checkpoint of the other task before anything is written
    payload = read_checkpoint(src)
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(dest) as tmp:
        torch.save(slim_payload(payload, weights), tmp)
    load_model(dest, task)
    card = {"file": dest.name, "task": task, "model": payload["config"]["model"], "sha256": sha256(dest),
            "bytes": dest.stat().st_size, "weights_dtype": weights, "epoch": payload.get("epoch"),
            "config": payload["config"]}
    if run is not None:
        run = Path(run)
        for name in ("summary.json", "done.json"):
            if (run / name).is_file():
                card[name.removesuffix(".json")] = json.loads((run / name).read_text())
        if (run / "chain_wall_s.txt").is_file():
            card["chain_wall_s"] = float((run / "chain_wall_s.txt").read_text())
    if eval_json is not None:
        card["held_out"] = json.loads(Path(eval_json).read_text())
    with atomic_path(dest.with_suffix(".json")) as tmp:
        Path(tmp).write_text(json.dumps(card, indent=2, default=str) + "\n")
    return card


def _seg_lines(card: dict) -> list[str]:
    h = card.get("held_out") or {}
    info = h.get("info", {})
    lines = [f"- held-out test: {info.get('frames', '?')} frames of recordings {', '.join(info.get('recordings', []))} "
             "(seeds never used in training), against the renderer's ground-truth labels", "",
             "| post-processing | P left | R left | F1 left | P right | R right | F1 right |", "|---|---:|---:|---:|---:|---:|---:|"]
    for key, name in (("raw", "raw argmax"), ("postprocessed", "largest component"), ("component_vote", "component vote")):
        c = (h.get(key) or {}).get("classes", {})
        if c:
            lines.append(f"| {name} | " + " | ".join(f"{c[s][m]:.3f}" for s in ("left", "right")
                                                      for m in ("precision", "recall", "f1")) + " |")
    conf = (h.get("raw") or {}).get("confusion")
    if conf:
        lines.append(f"- chirality (raw argmax, pixels): left called right {conf[1][2]:,}, right called left "
                     f"{conf[2][1]:,}; hand called background {conf[1][0] + conf[2][0]:,}, background called hand "
                     f"{conf[0][1] + conf[0][2]:,}")
    return lines


def _pose_lines(card: dict) -> list[str]:
    h = card.get("held_out") or {}
    net, base = h.get("network", {}), h.get("baseline", {})
    if not net:
        return ["- held-out scores: not available"]
    return [f"- held-out subject(s) {', '.join(h.get('test_subjects', []))} ({net.get('frames')} frames, a hand "
            "shape never seen in training): mean joint error "
            f"**{net['mean_error_mm']:.2f} mm**; mean-pose baseline {base.get('mean_error_mm', float('nan')):.2f} mm "
            f"(ratio {net['mean_error_mm'] / base['mean_error_mm']:.2f}); median worst joint "
            f"{net['median_worst_mm']:.1f} mm"]


def card_markdown(card: dict) -> str:
    """A model card (Markdown) from the card data :func:`ship` wrote."""
    cfg = card.get("config", {})
    wall = card.get("chain_wall_s")
    summ = card.get("summary") or {}
    lines = [f"## {card['file']} ({card['model']}, {card['task']})", "",
             f"- file: `models/{card['file']}`, {card['bytes'] / 1e6:.2f} MB, weights {card['weights_dtype']}, "
             f"sha256 `{card['sha256']}`",
             f"- trained {card.get('epoch')} epochs; recipe `tools/train_models.sh` (`make models`); "
             + (f"data + training + evaluation wall time {wall / 60:.1f} min" if wall else "wall time not recorded")
             + (f" (training alone {summ['wall_s'] / 60:.1f} min)" if summ.get("wall_s") else "")
             + " on a 2-core CPU shared with other jobs, niced",
             "- config: " + ", ".join(f"{k}={v}" for k, v in cfg.items()
                                      if k in ("model", "epochs", "lr", "batch_size", "crop", "ema", "lr_schedule",
                                               "class_weights", "size", "cube_mm", "max_train_frames", "data"))]
    lines += _seg_lines(card) if card["task"] == "seg" else _pose_lines(card)
    return "\n".join(lines) + "\n"


def write_cards(models_dir: str | os.PathLike = MODELS_DIR) -> Path:
    """``models_dir/README.md``: every ``*.json`` card there as Markdown."""
    from glovelabel.atomic import write_text

    d = Path(models_dir)
    cards = [json.loads(p.read_text()) for p in sorted(d.glob("*.json"))]
    text = ("# Shipped models\n\nGenerated by `python -m hpe_train.infer.weights cards` from the JSON cards beside "
            "the weights (written by `make models`). Synthetic training data only; see docs/models.md for what "
            "they do and do not do on real depth.\n\n" + "\n".join(card_markdown(c) for c in cards))
    write_text(d / "README.md", text)
    return d / "README.md"


def main(argv: list[str]) -> int:
    import argparse

    from glovelabel.cliutil import print_error
    from glovelabel.errors import GloveLabelError

    ap = argparse.ArgumentParser(prog="python -m hpe_train.infer.weights")
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("ship")
    s.add_argument("src")
    s.add_argument("dest")
    s.add_argument("--task", choices=("seg", "pose"), required=True)
    s.add_argument("--run")
    s.add_argument("--eval")
    s.add_argument("--weights", choices=WEIGHT_DTYPES, default="float16",
                   help="float16 (default) or int8 conv/linear weights with a scale per output channel")
    c = sub.add_parser("cards")
    c.add_argument("models_dir", nargs="?", default=str(MODELS_DIR))
    a = ap.parse_args(argv)
    try:
        if a.cmd == "cards":
            print(f"wrote {write_cards(a.models_dir)}")
            return 0
        card = ship(a.src, a.dest, a.task, a.run, a.eval, a.weights)
    except GloveLabelError as e:
        print_error(str(e))
        return 2
    print(f"shipped {a.dest} ({card['bytes'] / 1e6:.2f} MB, sha256 {card['sha256'][:16]}...)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
