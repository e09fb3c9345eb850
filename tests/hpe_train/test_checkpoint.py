"""The checkpoint reader runtime code uses: one clear line for every kind of wrong file."""

from __future__ import annotations

import pytest
import torch

from glovelabel.errors import TrainingError
from hpe_train.checkpoint import load_model, read_checkpoint
from hpe_train.engine import save_checkpoint
from hpe_train.models.registry import create_model


def _save(path, name):
    model = create_model(name)
    save_checkpoint(path, model=model, optimizer=None, epoch=1, config={"model": name}, metrics={})
    return model


def test_load_model_rebuilds_the_weights_in_eval_mode(tmp_path):
    src = _save(tmp_path / "seg.pt", "handseg-8")
    model, payload = load_model(tmp_path / "seg.pt", "seg")
    assert payload["config"]["model"] == "handseg-8" and not model.training
    for (k, a), (_, b) in zip(src.state_dict().items(), model.state_dict().items(), strict=True):
        assert torch.equal(a, b), k


def test_a_checkpoint_of_the_other_task_is_refused_by_name(tmp_path):
    _save(tmp_path / "seg.pt", "handseg-8")
    _save(tmp_path / "pose.pt", "crossinfomobilenet-640")
    with pytest.raises(TrainingError, match=r"seg.pt: a segmentation \(HandSeg\) checkpoint \(handseg-8\), "
                                            r"not a pose one"):
        load_model(tmp_path / "seg.pt", "pose")
    with pytest.raises(TrainingError, match=r"pose.pt: a pose checkpoint \(crossinfomobilenet-640\), not a "
                                            r"segmentation \(HandSeg\) one"):
        load_model(tmp_path / "pose.pt", "seg")


@pytest.mark.parametrize("content, message", [
    (None, "no such checkpoint file"),
    (b"not a zip", "not a readable hpe_train checkpoint"),
    ({"weights": 1}, "not an hpe_train checkpoint"),
    ({"format": "hpe_train.checkpoint", "format_version": 99}, "format version 99 is newer"),
    ({"format": "hpe_train.checkpoint", "format_version": 1, "config": {}}, "names no model"),
    ({"format": "hpe_train.checkpoint", "format_version": 1, "config": {"model": "resnet-9000"}},
     "model 'resnet-9000', which this version does not know"),
    ({"format": "hpe_train.checkpoint", "format_version": 1, "config": {"model": "handseg-8"},
      "model_state": {"x": torch.zeros(1)}}, "weights do not fit handseg-8"),
])
def test_bad_files_give_one_line(tmp_path, content, message):
    path = tmp_path / "bad.pt"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        torch.save(content, path)
    with pytest.raises(TrainingError) as e:
        load_model(path, "seg")
    assert message in str(e.value) and str(e.value).startswith(str(path)) and "\n" not in str(e.value)
    if content is None or isinstance(content, bytes):
        with pytest.raises(TrainingError):
            read_checkpoint(path)
