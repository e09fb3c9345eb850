"""Shipping (fp16 copies that load through hpe_train.checkpoint) and the ONNX Runtime backend."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from glovelabel.errors import TrainingError
from hpe_train.checkpoint import load_model
from hpe_train.infer.seg import HandSegPredictor
from hpe_train.infer.weights import sha256, ship


def test_ship_writes_fp16_that_loads_as_its_task(ckpts, tmp_path):
    dest = tmp_path / "models" / "seg.pt"
    card = ship(ckpts["seg"], dest, "seg")
    assert card["sha256"] == sha256(dest) and json.loads(dest.with_suffix(".json").read_text())["task"] == "seg"
    payload = torch.load(dest, weights_only=True)
    floats = [v for v in payload["model_state"].values() if v.is_floating_point()]
    assert floats and all(v.dtype == torch.float16 for v in floats)
    assert "optimizer_state" not in payload
    a, _ = load_model(ckpts["seg"], "seg")
    b, _ = load_model(dest, "seg")
    for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert y.dtype == x.dtype, k  # fp16 on disk, back to the model's own dtype on load
        if x.is_floating_point():
            torch.testing.assert_close(x, y, atol=2e-3 * max(1.0, float(x.abs().max())), rtol=1e-2)
    with pytest.raises(TrainingError, match="a segmentation"):
        ship(ckpts["seg"], tmp_path / "p.pt", "pose")
    assert not (tmp_path / "p.pt").exists()


def test_ship_int8_quarter_size_and_close_outputs(ckpts, tmp_path):
    """int8 conv / linear weights (a scale per output channel) load back into the float model;
    the pose network's outputs stay close to the float32 checkpoint's."""
    f16, i8 = tmp_path / "f16.pt", tmp_path / "i8.pt"
    ship(ckpts["pose"], f16, "pose")
    card = ship(ckpts["pose"], i8, "pose", weights="int8")
    assert card["weights_dtype"] == "int8" and i8.stat().st_size < 0.6 * f16.stat().st_size
    payload = torch.load(i8, weights_only=True)
    q = {k for k, v in payload["model_state"].items() if v.dtype == torch.int8}
    assert q and q == set(payload["quant_scales"])
    assert all(payload["model_state"][k].dim() >= 2 for k in q)
    a, _ = load_model(ckpts["pose"], "pose")
    b, _ = load_model(i8, "pose")
    assert all(v.dtype == torch.float32 for v in b.state_dict().values() if v.is_floating_point())
    x = torch.rand(2, 1, 96, 96) * 2 - 1
    with torch.no_grad():
        ja, jb = a(x)["joints"], b(x)["joints"]
    assert torch.isfinite(jb).all()
    assert float((ja - jb).abs().max()) <= 0.05 * max(1.0, float(ja.abs().max()))


def test_onnx_matches_torch(ckpts, right_hand):
    depth, _, _, _ = right_hand
    t = HandSegPredictor(ckpts["seg"], backend="torch")
    o = HandSegPredictor(ckpts["seg"], backend="onnx", threads=1)
    lt, lo = t.logits(depth), o.logits(depth)
    assert lt.shape == (3, 112, 160) and np.abs(lt - lo).max() < 1e-3
    np.testing.assert_array_equal(t.predict(depth), o.predict(depth))


def test_cards_markdown_from_the_card_data(ckpts, tmp_path):
    from hpe_train.infer.weights import write_cards

    ship(ckpts["pose"], tmp_path / "pose.pt", "pose")
    card = json.loads((tmp_path / "pose.json").read_text())
    card["held_out"] = {"test_subjects": ["P5"], "network": {"frames": 10, "mean_error_mm": 20.0, "median_worst_mm": 40.0},
                        "baseline": {"mean_error_mm": 40.0}}
    (tmp_path / "pose.json").write_text(json.dumps(card))
    text = write_cards(tmp_path).read_text()
    assert card["sha256"] in text and "**20.00 mm**" in text and "(ratio 0.50)" in text
