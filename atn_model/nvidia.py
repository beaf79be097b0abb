"""NVIDIA's PilotNet (Bojarski et al. 2016) as the paper's baseline: five convolutions
24/36/48 (5x5, stride 2) and 64/64 (3x3), each followed by batch norm, ReLU and dropout (the
paper's addition), then a fully connected head 100-50-10-1."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from atn_model import preprocess
from atn_model.config import ModelConfig
from atn_model.normalisation import Normalisation

# (out channels, kernel, stride) of PilotNet's convolutions.
PILOTNET_CONVS = ((24, 5, 2), (36, 5, 2), (48, 5, 2), (64, 3, 1), (64, 3, 1))
PILOTNET_FC = (100, 50, 10)


class ConvBlock(nn.Module):
    """conv -> batch norm -> ReLU -> dropout, the paper's unit."""

    def __init__(self, in_ch: int, out_ch: int, kernel: int, stride: int, dropout: float) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_ch, out_ch, kernel, stride)
        self.bn = nn.BatchNorm2d(out_ch)
        self.drop = nn.Dropout2d(dropout)

    def forward(self, x: Tensor) -> Tensor:
        return self.finish(self.conv(x))

    def finish(self, y: Tensor) -> Tensor:
        """What follows the convolution, on its output `y`."""
        return self.drop(torch.relu(self.bn(y)))


class NvidiaConvs(nn.Module):
    """PilotNet's convolutional stack: the `base` backbone of the ATN."""

    def __init__(self, in_ch: int = 3, dropout: float = 0.1) -> None:
        super().__init__()
        blocks, ch = [], in_ch
        for out_ch, kernel, stride in PILOTNET_CONVS:
            blocks.append(ConvBlock(ch, out_ch, kernel, stride, dropout))
            ch = out_ch
        self.blocks = nn.Sequential(*blocks)
        self.out_channels = ch

    def forward(self, x: Tensor) -> Tensor:
        return self.blocks(x)


def mlp(sizes: tuple[int, ...], dropout: float = 0.0) -> nn.Sequential:
    """Linear layers with ReLU between; the last layer has no activation."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
            if dropout:
                layers.append(nn.Dropout(dropout))
    return nn.Sequential(*layers)


def conv_output_size(module: nn.Module, in_ch: int, height: int, width: int) -> int:
    """Flattened feature size of `module` on one input, measured rather than derived by hand."""
    with torch.no_grad():
        was_training = module.training
        module.eval()
        out = module(torch.zeros(1, in_ch, height, width))
        module.train(was_training)
    return int(out.numel())


class PilotNet(nn.Module):
    """The baseline: one preprocessed frame in, one angle (degrees) out."""

    def __init__(self, cfg: ModelConfig, norm: Normalisation | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        self.norm = norm if norm is not None else Normalisation()  # its angles' frame only
        self.convs = NvidiaConvs(3, cfg.dropout)
        n = conv_output_size(self.convs, 3, cfg.input_height, cfg.input_width)
        self.head = mlp((n, *PILOTNET_FC, 1), dropout=0.0)
        self.feature_dim = n

    def encode(
        self, frames: Tensor, flow_px: Tensor | None = None, prev_frames: Tensor | None = None
    ) -> dict[str, Tensor]:
        """Per-frame features; `flow_px` and `prev_frames` are ignored (PilotNet has neither)."""
        x = preprocess.images(frames, self.cfg)
        return {"features": self.convs(x).flatten(1)}

    def decode(
        self,
        features: Tensor,
        kin: Tensor | None = None,
        kin_mask: Tensor | None = None,
        prev_deg: Tensor | None = None,
        prev_mask: Tensor | None = None,
        rollout: bool = False,
    ) -> Tensor:
        """(B, T, F) window features to (B, T) angles; each frame on its own."""
        return self.head(features).squeeze(-1) * self.cfg.steer_scale_deg

    def forward(self, batch: dict[str, Tensor], rollout: bool = False) -> dict[str, Tensor]:
        """A window batch (frames (B, T, ...)) or a run batch (frames (F, ...), each window's
        places among them in `window_frames` (B, T)) to angles (B, T)."""
        frames = batch["frames"]
        if "window_frames" in batch:
            feats = self.encode(frames)["features"][batch["window_frames"]]
            return {"steering": self.decode(feats)}
        b, t = frames.shape[:2]
        feats = self.encode(frames.flatten(0, 1))["features"].view(b, t, -1)
        return {"steering": self.decode(feats)}
