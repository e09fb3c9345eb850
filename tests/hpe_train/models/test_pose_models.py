"""Pose networks: output contract, trainability, thesis Table 3 sizes, determinism, tracing."""

from __future__ import annotations

import math

import pytest
import torch

from glovelabel.errors import ConfigError
from hpe_train.models import create_model, list_models
from hpe_train.models.blocks import BneckSpec, subnetwork_counts
from hpe_train.models.crossinfomobilenet import build_crossinfomobilenet
from hpe_train.models.joints import FINGER_JOINTS, PALM_JOINTS
from hpe_train.profiling import count_mult_adds, count_params

from hpe_train.models.thesis import THESIS_PARTS  # noqa: E402
from hpe_train.models.thesis import THESIS_SIZES as THESIS  # noqa: E402

TOL = 0.03
SHAPES = {
    "joints": (2, 21, 3), "palm_joints": (2, 6, 3), "finger_joints": (2, 15, 3),
    "heatmaps": (2, 21, 24, 24), "palm_heatmaps": (2, 6, 24, 24), "finger_heatmaps": (2, 15, 24, 24),
}
POSE_MODELS = sorted(THESIS)


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="module")
def models():
    """Every registered pose model, built once (seeded) for the whole module."""
    torch.manual_seed(0)
    return {name: create_model(name) for name in list_models(task="pose")}


@pytest.fixture(scope="module")
def batch():
    g = torch.Generator().manual_seed(1)
    return torch.rand((2, 1, 96, 96), generator=g) * 2 - 1


def test_registry_has_every_thesis_variant():
    # Other test modules may register "test-*" stand-ins in the same process.
    assert {n for n in list_models(task="pose") if not n.startswith("test-")} == set(THESIS)


def test_joint_sets_partition_msra_joints():
    assert PALM_JOINTS == (0, 1, 5, 9, 13, 17)
    assert len(FINGER_JOINTS) == 15 and list(FINGER_JOINTS) == sorted(FINGER_JOINTS)
    assert sorted(PALM_JOINTS + FINGER_JOINTS) == list(range(21))


@pytest.mark.parametrize("name", POSE_MODELS)
def test_output_contract(models, batch, name):
    model = models[name].eval()
    with torch.no_grad():
        out = model(batch)
    assert set(out) == set(SHAPES)
    for key, shape in SHAPES.items():
        assert tuple(out[key].shape) == shape, key
        assert out[key].dtype == torch.float32
        assert torch.isfinite(out[key]).all(), key
    # The two samples differ, so must the predictions (the input actually reaches the outputs).
    assert not torch.allclose(out["joints"][0], out["joints"][1])


@pytest.mark.parametrize("name", POSE_MODELS)
def test_gradients_reach_first_layer(models, batch, name):
    model = models[name].train()
    model.zero_grad(set_to_none=True)
    out = model(batch)
    loss = sum((v ** 2).mean() for v in out.values())
    loss.backward()
    first = next(m for m in model.modules() if isinstance(m, torch.nn.Conv2d))
    assert first.in_channels == 1
    g = first.weight.grad
    assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0
    model.zero_grad(set_to_none=True)


@pytest.mark.parametrize("name", POSE_MODELS)
def test_size_matches_thesis_table3(models, name):
    params, macs = THESIS[name]
    model = models[name]
    got_p, got_m = count_params(model), count_mult_adds(model, (1, 96, 96))
    assert abs(got_p / params - 1) < TOL, (got_p, params)
    assert abs(got_m / macs - 1) < TOL, (got_m, macs)


def test_regressor_width_deltas_are_exact(models):
    """Only the regressor depends on n, so Table 3's differences between variants must be hit exactly."""
    base_p = count_params(models["crossinfomobilenet-640"])
    base_m = count_mult_adds(models["crossinfomobilenet-640"], (1, 96, 96))
    for n in (1024, 512, 128, 64):
        name = f"crossinfomobilenet-{n}"
        assert count_params(models[name]) - base_p == THESIS[name][0] - THESIS["crossinfomobilenet-640"][0]
        assert (count_mult_adds(models[name], (1, 96, 96)) - base_m
                == THESIS[name][1] - THESIS["crossinfomobilenet-640"][1])


@pytest.mark.parametrize("name", sorted(THESIS_PARTS))
def test_subnetworks_match_thesis(models, name):
    counts = subnetwork_counts(models[name])
    for part, (params, macs) in THESIS_PARTS[name].items():
        got_p, got_m = counts[part]
        assert abs(got_p / params - 1) < TOL, (part, got_p, params)
        assert abs(got_m / macs - 1) < TOL, (part, got_m, macs)
    # The parts cover the whole network with nothing counted twice.
    assert sum(p for p, _ in counts.values()) == count_params(models[name])
    assert sum(m for _, m in counts.values()) == count_mult_adds(models[name], (1, 96, 96))


@pytest.mark.parametrize("name", ["crossinfonet", "crossinfomobilenet-640", "crossinfomobilenet-640-d0.6"])
def test_eval_mode_is_deterministic(models, batch, name):
    model = models[name].eval()
    with torch.no_grad():
        a, b = model(batch), model(batch)
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_dropout_variants_differ_in_train_mode_only(models, batch):
    plain = models["crossinfomobilenet-640"]
    for name in ("crossinfomobilenet-640-d0.4", "crossinfomobilenet-640-d0.6"):
        dropped = models[name]
        assert count_params(dropped) == count_params(plain)
        dropped.load_state_dict(plain.state_dict())
        plain.eval()
        dropped.eval()
        with torch.no_grad():
            assert torch.equal(plain(batch)["joints"], dropped(batch)["joints"])
        plain.train()
        dropped.train()
        torch.manual_seed(2)
        with torch.no_grad():
            p1, p2 = plain(batch)["joints"], plain(batch)["joints"]
            d1, d2 = dropped(batch)["joints"], dropped(batch)["joints"]
        # Train-mode BatchNorm uses batch statistics: deterministic; dropout is not.
        assert torch.equal(p1, p2)
        assert not torch.allclose(d1, d2)
        # Heatmaps come before the regressor, so dropout must not touch them.
        with torch.no_grad():
            assert torch.equal(dropped(batch)["heatmaps"], plain(batch)["heatmaps"])


def test_jit_trace_matches_eager(models, batch):
    model = models["crossinfomobilenet-640"].eval()
    with torch.no_grad():
        traced = torch.jit.trace(model, batch[:1], strict=False)
        eager, got = model(batch), traced(batch)
    for key in eager:
        torch.testing.assert_close(got[key], eager[key], rtol=1e-5, atol=1e-5)


def test_mismatched_refiner_width_is_a_config_error():
    with pytest.raises(ConfigError, match="168"):
        build_crossinfomobilenet(refine_first=BneckSpec(5, 384, 160, False, "HS", 1))


def test_unknown_activation_is_a_config_error():
    with pytest.raises(ConfigError, match="activation"):
        build_crossinfomobilenet(head=BneckSpec(5, 288, 112, False, "XX", 1))


def test_a_few_adam_steps_fit_a_fixed_batch(batch):
    """The network is trainable end to end: joint error on one fixed batch drops within 15 steps."""
    torch.manual_seed(3)
    model = create_model("crossinfomobilenet-64").train()
    target = torch.rand((2, 21, 3), generator=torch.Generator().manual_seed(4)) - 0.5
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(15):
        out = model(batch)
        loss = torch.nn.functional.mse_loss(out["joints"], target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert all(math.isfinite(v) for v in losses)
    assert losses[-1] < 0.5 * losses[0], losses


@pytest.mark.slow
@pytest.mark.parametrize("name", ["crossinfonet", "crossinfomobilenet-640"])
def test_onnx_export_matches_torch(models, batch, tmp_path, name):
    onnxruntime = pytest.importorskip("onnxruntime")
    model = models[name].eval()
    path = tmp_path / f"{name}.onnx"
    names = list(SHAPES)
    torch.onnx.export(model, (batch,), str(path), input_names=["depth"], output_names=names,
                      dynamic_axes={"depth": {0: "batch"}, **{n: {0: "batch"} for n in names}},
                      opset_version=17, dynamo=False)
    sess = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = dict(zip(names, sess.run(names, {"depth": batch.numpy()}), strict=True))
    with torch.no_grad():
        ref = model(batch)
    for key in names:
        torch.testing.assert_close(torch.from_numpy(got[key]), ref[key], rtol=1e-4, atol=1e-4)


def test_hswish_is_thesis_equation_9():
    from hpe_train.models.blocks import HSwish

    x = torch.linspace(-5, 5, 101)
    torch.testing.assert_close(HSwish()(x), x * torch.clamp(x + 3, 0, 6) / 6)


def test_se_widths_follow_mobilenetv3_rounding():
    from hpe_train.models.blocks import make_divisible

    # exp/4 for the MobileNetV3-Small expansions 16, 96, 240, 120, 144, 288, 576
    assert [make_divisible(e / 4) for e in (16, 96, 240, 120, 144, 288, 576)] == [8, 24, 64, 32, 40, 72, 144]


def test_blocks_shapes_and_shortcuts():
    from hpe_train.models.blocks import InvertedResidual, ResNetBottleneck

    x = torch.randn(2, 24, 12, 12)
    same = InvertedResidual(24, 88, 24, 3, 1)
    down = InvertedResidual(24, 96, 40, 5, 2, se=True, act_layer=torch.nn.Hardswish)
    assert same.has_residual and not down.has_residual
    assert isinstance(InvertedResidual(16, 16, 16).expand, torch.nn.Identity)
    assert tuple(same(x).shape) == (2, 24, 12, 12) and tuple(down(x).shape) == (2, 40, 6, 6)
    proj = ResNetBottleneck(24, 16, 64, stride=2)
    pool = ResNetBottleneck(24, 8, 24, stride=2)
    assert isinstance(proj.shortcut, torch.nn.Sequential) and isinstance(pool.shortcut, torch.nn.MaxPool2d)
    assert tuple(proj(x).shape) == (2, 64, 6, 6) and tuple(pool(x).shape) == (2, 24, 6, 6)
    assert (pool(x) >= 0).all()  # ResNet-v1 applies the activation after the addition
