"""The inference copy `drive` runs (batch norms folded into the convolutions, channels-last
weights, oneDNN for the convolutions of few input channels) gives the trained model's features
and angles to float rounding, and leaves the trained model as it was."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from atn_model.config import ModelConfig
from atn_model.fused import InferenceConv2d, fused_for_inference
from atn_model.models import build_model
from tests.fixtures.seeds import seed

CONFIGS = {
    "atn-base": ModelConfig(),
    "atn-vgg": ModelConfig(backbone="vgg"),
    "atn-resnet": ModelConfig(backbone="resnet"),
    "nvidia": ModelConfig(model="nvidia"),
}


def _trained_looking(cfg: ModelConfig) -> nn.Module:
    """A model whose batch norms hold statistics and affine terms far from their defaults, as
    training leaves them, so folding them is not folding an identity."""
    torch.manual_seed(seed(0))
    model = build_model(cfg).eval()
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.3, 3.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.3, 0.3)
    return model


def _inputs(n: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    rng = np.random.default_rng(seed(0))
    frames = torch.from_numpy(rng.integers(0, 256, (n, 160, 320, 3), dtype=np.uint8))
    flow = torch.from_numpy(rng.normal(0, 2, (n, 160, 320, 2)).astype(np.float32))
    return frames, flow


@pytest.mark.parametrize("name", CONFIGS)
def test_fused_model_encodes_as_the_trained_one(name):
    model = _trained_looking(CONFIGS[name])
    before = {k: v.clone() for k, v in model.state_dict().items()}
    fused = fused_for_inference(model)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in fused.modules())
    convs = [m for m in fused.modules() if isinstance(m, nn.Conv2d)]
    assert convs and all(type(m) is InferenceConv2d for m in convs)
    assert all(m.weight.is_contiguous(memory_format=torch.channels_last) for m in convs)
    frames, flow = _inputs()
    with torch.inference_mode():
        want = model.encode(frames, flow)["features"]
        got = fused.encode(frames, flow)["features"]
    assert want.abs().max() > 0.1
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)
    # The trained model is untouched: its own batch norms and weights, in their own layout.
    after = model.state_dict()
    assert before.keys() == after.keys()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert any(isinstance(m, nn.BatchNorm2d) for m in model.modules())


def test_fusing_a_model_in_training_mode_is_refused():
    model = build_model(CONFIGS["atn-base"]).train()
    with pytest.raises(ValueError, match="eval mode"):
        fused_for_inference(model)


@pytest.mark.parametrize("channels", [3, 16])  # oneDNN, torch's own choice
@pytest.mark.parametrize("size", [(8, 25), (33, 100)])  # below and above torch's own cut
def test_inference_conv_is_the_convolution(size, channels):
    torch.manual_seed(seed(1))
    conv = InferenceConv2d(channels, 8, 3, padding=1)
    x = torch.randn(1, channels, *size).contiguous(memory_format=torch.channels_last)
    want = F.conv2d(x, conv.weight, conv.bias, padding=1)
    with torch.inference_mode():
        torch.testing.assert_close(conv(x), want, rtol=1e-5, atol=1e-5)
    # With gradients wanted it is torch's own convolution, which has a backward.
    x.requires_grad_(True)
    conv(x).sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0


def test_padding_modes_and_sequential_pairs_survive_the_fusing():
    """A conv padded by reflection, its batch norm after it in a Sequential: folded, the
    norm gone, the padding still reflection (torch's own path, not oneDNN's zeros)."""
    torch.manual_seed(seed(2))
    net = nn.Sequential(
        nn.Conv2d(3, 4, 3, padding=1, padding_mode="reflect"), nn.BatchNorm2d(4), nn.ReLU()
    )
    with torch.no_grad():
        net[1].running_mean.uniform_(-1, 1)
        net[1].running_var.uniform_(0.5, 2.0)
    net.eval()
    fused = fused_for_inference(net)
    assert [type(m) for m in fused] == [InferenceConv2d, nn.ReLU]
    x = torch.randn(1, 3, 9, 11).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        torch.testing.assert_close(fused(x), net(x), rtol=1e-5, atol=1e-5)
