"""HandSeg matches the thesis's Listing 1: parameter counts, mult-adds, and layer-for-layer outputs."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from hpe_train.models.registry import create_model, get_entry, list_models
from hpe_train.profiling import count_mult_adds, count_params

torch.set_num_threads(1)

THESIS_PARAMS = {8: 78_795, 16: 312_467, 32: 1_244_451, 64: 4_966_979}


class _UpConvolution(nn.Module):  # Listing 1, verbatim apart from formatting
    def __init__(self, in_depth, out_depth, kernel_size, stride=2):
        super().__init__()
        self.deconv = nn.ConvTranspose2d(in_depth, out_depth, kernel_size, stride, padding=1)
        self.bn = nn.BatchNorm2d(out_depth)

    def forward(self, x, upper_layer_activation):
        x = F.relu(self.bn(self.deconv(x)))
        return torch.cat((upper_layer_activation, x), dim=1)


class _ListingHandSegNet(nn.Module):  # Listing 1 with ncc = [c, 2c, 4c, 8c]
    def __init__(self, c):
        super().__init__()
        ncc = [c, 2 * c, 4 * c, 8 * c]
        self.conv_1 = nn.Conv2d(1, ncc[0], kernel_size=3, stride=2, padding=1)
        self.conv_2 = nn.Conv2d(ncc[0], ncc[1], kernel_size=3, stride=2, padding=1)
        self.bn_2 = nn.BatchNorm2d(ncc[1])
        self.conv_3 = nn.Conv2d(ncc[1], ncc[2], kernel_size=3, stride=2, padding=1)
        self.bn_3 = nn.BatchNorm2d(ncc[2])
        self.conv_4 = nn.Conv2d(ncc[2], ncc[3], kernel_size=3, stride=2, padding=1)
        self.bn_4 = nn.BatchNorm2d(ncc[3])
        self.up_1 = _UpConvolution(ncc[3] * 1, ncc[2], 4)
        self.up_2 = _UpConvolution(ncc[2] * 2, ncc[1], 4)
        self.up_3 = _UpConvolution(ncc[1] * 2, ncc[0], 4)
        self.out = nn.ConvTranspose2d(ncc[0] * 2, 3, kernel_size=4, stride=2, padding=1)

    def forward(self, x):
        x1 = F.leaky_relu(self.conv_1(x))
        x2 = F.leaky_relu(self.bn_2(self.conv_2(x1)))
        x3 = F.leaky_relu(self.bn_3(self.conv_3(x2)))
        x = F.relu(self.bn_4(self.conv_4(x3)))
        return self.out(self.up_3(self.up_2(self.up_1(x, x3), x2), x1))


def test_registry_has_all_four_variants():
    names = list_models("seg")
    assert {f"handseg-{c}" for c in THESIS_PARAMS} <= set(names)
    for n in names:
        if n.startswith("handseg-"):
            e = get_entry(n)
            assert e.input_shape == (1, 240, 320) and e.task == "seg"


@pytest.mark.parametrize("name", [n for n in list_models("seg") if n.startswith("handseg-")])
def test_param_counts_equal_listing_1(name):
    c = get_entry(name).kwargs["c"]
    model = create_model(name)
    assert count_params(model) == THESIS_PARAMS[c]
    assert count_params(model) == count_params(_ListingHandSegNet(c))


def test_mult_adds_handseg8():
    assert round(count_mult_adds(create_model("handseg-8"), (1, 240, 320)) / 1e6, 2) == 81.87


@pytest.mark.parametrize("c", [8, 16])
def test_outputs_equal_listing_1_with_same_weights(c):
    ours = create_model(f"handseg-{c}").eval()
    ref = _ListingHandSegNet(c).eval()
    torch.manual_seed(1)
    for p in ref.parameters():
        nn.init.normal_(p, std=0.2)
    ref_sd = list(ref.state_dict().values())
    # Same module order as Listing 1, so the state dicts line up entry by entry.
    ours.load_state_dict(dict(zip(ours.state_dict().keys(), ref_sd, strict=True)))
    x = torch.randn(2, 1, 240, 320)
    with torch.no_grad():
        y = ours(x)
        assert y.shape == (2, 3, 240, 320) and torch.isfinite(y).all()
        assert torch.allclose(y, ref(x), atol=1e-5)


def test_rejects_size_not_multiple_of_16():
    with pytest.raises(ValueError, match="multiples of 16"):
        create_model("handseg-8")(torch.zeros(1, 1, 100, 100))
