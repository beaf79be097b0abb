"""The Auxiliary Task Network (Chen et al.): per frame, a SegNet segmentation map and an optical
flow map are stacked in depth with the image and fed to a CNN backbone; the CNN features,
concatenated with vehicle kinematics and the previous steering angle, run through an LSTM over
a window of w frames; a fully connected head 256-128-64 with tanh gives the angle in +-90 deg.

The work is split in two so that evaluation and the closed-loop policy can reuse per-frame work:
`encode` (per frame, the expensive part) and `decode` (per window, cheap).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor, nn

import schemas
from atn_model import preprocess
from atn_model.backbones import Backbone
from atn_model.config import KINEMATICS_DIM, ModelConfig
from atn_model.flownet import FlowNetSimple
from atn_model.normalisation import Normalisation
from atn_model.nvidia import mlp
from atn_model.segnet import SegNet


class ATN(nn.Module):
    """The network of the paper's Fig. 1, every auxiliary part switchable by `ModelConfig`."""

    def __init__(self, cfg: ModelConfig, norm: Normalisation | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        self.norm = norm if norm is not None else Normalisation()
        self.imagenet = cfg.backbone in ("vgg", "resnet")
        self.segnet = SegNet(3, schemas.NUM_CLASSES, cfg.seg_width) if cfg.seg else None
        self.flownet = FlowNetSimple(cfg.flow_width) if cfg.flow == "learned" else None
        in_ch = 3 + (schemas.NUM_CLASSES if cfg.seg else 0) + (2 if cfg.flow != "none" else 0)
        self.in_channels = in_ch
        self.backbone = Backbone(cfg.backbone, in_ch, cfg.dropout)
        self.feature_dim = self._measure_features()
        rnn_in = self.feature_dim + (KINEMATICS_DIM if cfg.kinematics else 0)
        self.lstm = nn.LSTM(rnn_in, cfg.lstm_hidden, batch_first=True) if cfg.lstm else None
        head_in = cfg.lstm_hidden if cfg.lstm else rnn_in
        self.head = mlp((head_in, *cfg.head, 1))
        # Inputs of the CNN replaced by an uninformative value at evaluation, to measure how much
        # the model relies on each (`atn_model.evaluate.reliance`): image, segmentation, flow.
        self.knockout: frozenset[str] = frozenset()
        # The segmentation's upsampling folded into the backbone's first convolution where it
        # can be (`upsampled_conv`); False computes it as written (the tests compare the two).
        self.fuse_upsampling = True
        self._first_conv_cache: dict[str, tuple[tuple, Tensor]] = {}  # `_first_conv_weight`
        self.segnet_frozen = False  # `freeze_segnet`: SegNet stays in eval mode while training
        self.register_buffer("kin_center", torch.tensor(self.norm.kin_center), persistent=False)
        self.register_buffer("kin_scale", torch.tensor(self.norm.kin_scale), persistent=False)

    def freeze_segnet(self) -> None:
        """Hold SegNet as it is: no gradients, batch-norm statistics unchanged."""
        if self.segnet is None:
            raise ValueError("the model has no SegNet to freeze")
        self.segnet.requires_grad_(False)
        self.segnet_frozen = True
        self.segnet.eval()

    def train(self, mode: bool = True) -> ATN:
        super().train(mode)
        if self.segnet_frozen and self.segnet is not None:
            self.segnet.eval()
        return self

    def _measure_features(self) -> int:
        with torch.no_grad():
            was = self.backbone.training
            self.backbone.eval()
            x = torch.zeros(1, self.in_channels, self.cfg.input_height, self.cfg.input_width)
            x = preprocess.rescale(x, self.cfg.backbone_input_scale)
            n = self.backbone(x).shape[1]
            self.backbone.train(was)
        return int(n)

    # -- per frame ----------------------------------------------------------------------------

    def encode(
        self,
        frames: Tensor,
        flow_px: Tensor | None = None,
        prev_frames: Tensor | None = None,
        flow_input: Callable[[], Tensor] | None = None,
    ) -> dict[str, Tensor]:
        """uint8 (N, H, W, 3) frames (+ DIS flow (N, H, W, 2), or the previous frames for the
        learned flow) to CNN features (N, F), with segmentation logits and flow when used.

        `flow_input` instead of `flow_px`: a call giving `dis_flow_input(flow_px)`, made only
        once SegNet is done, so a streaming caller can compute the flow alongside it (see also
        `folds_upsampling`)."""
        cfg = self.cfg
        img = self.image_input(frames)
        size = img.shape[-2:]
        parts, out = [self._knocked("image", img)], {}
        seg_probs = None
        if self.segnet is not None:
            logits, probs = self.segment(img)
            out["seg_logits"] = logits
            if self.folds_upsampling():
                seg_probs = probs  # upsampled inside the backbone's first convolution
            else:
                parts.append(self._knocked("segmentation", preprocess.resize(probs, size)))
        if self.flownet is not None:
            prev = frames if prev_frames is None else prev_frames
            prev_img = self.image_input(prev)
            pair = preprocess.rescale(torch.cat([prev_img, img], dim=1), cfg.flow_net_scale)
            flow = preprocess.resize(self.flownet(pair), size)
            out["flow"] = flow
            parts.append(self._knocked("flow", self._stable(flow)))
        elif cfg.flow == "dis":
            if flow_input is not None:
                parts.append(flow_input())
            elif flow_px is None:
                raise ValueError("this model takes DIS flow: the window reader needs flow=True")
            else:
                parts.append(self.dis_flow_input(flow_px))
        if seg_probs is not None:
            out["features"] = self.features_folded(self.first_conv_part(parts), seg_probs)
            return out
        x = preprocess.rescale(torch.cat(parts, dim=1), cfg.backbone_input_scale)
        out["features"] = self.backbone(_nhwc(x))
        return out

    def image_input(self, frames: Tensor) -> Tensor:
        """uint8 (N, H, W, 3) frames to the network's image channels (N, 3, h, w)."""
        return preprocess.images(frames, self.cfg, self.imagenet)

    def segment(self, img: Tensor) -> tuple[Tensor, Tensor]:
        """`image_input` to SegNet's logits and class probabilities, at `seg_scale`."""
        assert self.segnet is not None
        logits = self.segnet(_nhwc(preprocess.rescale(img, self.cfg.seg_scale)))
        return logits, torch.softmax(logits, dim=1)

    def dis_flow_input(self, flow_px: Tensor) -> Tensor:
        """DIS flow (N, H, W, 2) in camera pixels to the backbone's flow channels."""
        return self._knocked("flow", self._stable(preprocess.flow(flow_px, self.cfg)))

    def folds_upsampling(self) -> bool:
        """Whether the segmentation's 2x upsampling goes into the base backbone's first
        convolution (`upsampled_conv`): the base backbone at full input size, SegNet's maps
        (the size of its input) exactly half that size, nothing knocked out. Then `encode` is
        `features_folded(first_conv_part([image, flow]), probs)`, which a streaming caller
        may compute in those pieces, the first part on the flow's thread."""
        size = (self.cfg.input_height, self.cfg.input_width)
        return (
            self.segnet is not None
            and self.fuse_upsampling
            and self.cfg.backbone == "base"
            and self.cfg.backbone_input_scale == 1.0
            and not self.knockout
            and _is_5x5_stride_2(self.backbone.net.blocks[0].conv)
            and preprocess.scaled_size(size, self.cfg.seg_scale) == (size[0] // 2, size[1] // 2)
            and size[0] % 2 == 0
            and size[1] % 2 == 0
        )

    def first_conv_part(self, parts: list[Tensor]) -> Tensor:
        """The backbone's first convolution of the image and flow channels alone (bias
        included); `features_folded` adds the segmentation's share."""
        assert self.segnet is not None
        first = self.backbone.net.blocks[0].conv
        others = self._first_conv_weight("others", first.weight, self.segnet.num_classes)
        return F.conv2d(_nhwc(torch.cat(parts, dim=1)), others, first.bias, stride=2)

    def features_folded(self, first_part: Tensor, probs: Tensor) -> Tensor:
        """The backbone on cat(image, upsample(probs), flow) without making the upsampled
        maps: the first convolution is linear in its input channels, so it is the convolution
        of image and flow (`first_part`) plus `upsampled_conv` of the half-size probabilities
        (the same numbers to float rounding; no full-size maps, their gradient taken at half
        size)."""
        net = self.backbone.net
        first = net.blocks[0]
        folded = self._first_conv_weight("folded", first.conv.weight, probs.shape[1])
        y = first_part + folded_conv(_nhwc(probs), folded, first_part.shape[-2:])
        h = first.finish(y)
        for block in net.blocks[1:]:
            h = block(h)
        return self.backbone.pool(h).flatten(1)

    def _first_conv_weight(self, part: str, weight: Tensor, classes: int) -> Tensor:
        """The first convolution's weights for image and flow ("others"), or those of the
        probabilities folded with the upsampling ("folded"). Without gradients (inference)
        each is kept until the weights change: at batch 1 making them is a large share of the
        backbone's time."""
        key = (weight.data_ptr(), weight._version, classes)
        kept = self._first_conv_cache.get(part)
        if not torch.is_grad_enabled() and kept is not None and kept[0] == key:
            return kept[1]
        if part == "others":
            made = torch.cat([weight[:, :3], weight[:, 3 + classes :]], dim=1)
        else:
            made = fold_upsampling(weight[:, 3 : 3 + classes])
        if not torch.is_grad_enabled():
            self._first_conv_cache[part] = (key, made)
        return made

    def _stable(self, flow: Tensor) -> Tensor:
        return preprocess.stabilise(flow) if self.cfg.flow_stabilise else flow

    def _knocked(self, name: str, x: Tensor) -> Tensor:
        """`x`, or its uninformative stand-in when `name` is knocked out: a grey image, equal
        class probabilities, no motion."""
        if name not in self.knockout:
            return x
        if name == "segmentation":
            return torch.full_like(x, 1.0 / x.shape[1])
        return torch.zeros_like(x)

    # -- per window ---------------------------------------------------------------------------

    def _kin(self, kin: Tensor, kin_mask: Tensor, prev: Tensor, prev_mask: Tensor) -> Tensor:
        if not self.cfg.prev_steering_input:
            prev_mask = torch.zeros_like(prev_mask)  # seen as absent, as kinematics dropout does
        return preprocess.kinematics_vector(
            kin,
            kin_mask,
            prev,
            prev_mask,
            self.kin_center,
            self.kin_scale,
            self.norm.prev_scale_deg,
        )

    def _angle(self, h: Tensor) -> Tensor:
        """tanh output scaled to +-max_steer_deg; the pre-activation counts steer_scale_deg."""
        top = self.cfg.max_steer_deg
        return torch.tanh(self.head(h).squeeze(-1) * (self.cfg.steer_scale_deg / top)) * top

    def decode(
        self,
        features: Tensor,
        kin: Tensor | None = None,
        kin_mask: Tensor | None = None,
        prev_deg: Tensor | None = None,
        prev_mask: Tensor | None = None,
        rollout: bool = False,
    ) -> Tensor:
        """(B, T, F) features of a window, oldest first, to (B, T) angles in degrees.

        Frame t's output sees frames <= t. With `rollout`, the previous steering of frame t > 0
        is the network's own (detached) output for frame t-1 instead of `prev_deg[:, t]`.
        """
        if not self.cfg.kinematics:
            return self._angle(self._temporal(features))
        assert kin is not None and kin_mask is not None and prev_deg is not None
        if prev_mask is None:
            prev_mask = torch.ones_like(prev_deg)
        if not rollout:
            x = torch.cat([features, self._kin(kin, kin_mask, prev_deg, prev_mask)], dim=-1)
            return self._angle(self._temporal(x))
        outs, state, prev, pmask = [], None, prev_deg[:, 0], prev_mask[:, 0]
        for t in range(features.shape[1]):
            k = self._kin(kin[:, t : t + 1], kin_mask[:, t : t + 1], prev[:, None], pmask[:, None])
            x = torch.cat([features[:, t : t + 1], k], dim=-1)
            if self.lstm is not None:
                h, state = _lstm_step(self.lstm, x, state)
            else:
                h = x
            y = self._angle(h)[:, 0]
            outs.append(y)
            prev, pmask = y.detach(), torch.ones_like(y)
        return torch.stack(outs, dim=1)

    # -- per frame of a stream --------------------------------------------------------------

    def step_input(
        self,
        features: Tensor,
        kin: Tensor | None = None,
        kin_mask: Tensor | None = None,
        prev_deg: Tensor | None = None,
        prev_mask: Tensor | None = None,
    ) -> Tensor:
        """The part of `decode` that sees one frame alone: (B, F) features (+ (B, 4) kinematics
        and mask, (B,) previous steering and mask) to (B, G), the LSTM's input projection (the
        head's input without an LSTM). A streaming caller keeps it for every window the frame
        is in, instead of recomputing it once per window (`step_chains`)."""
        x = features
        if self.cfg.kinematics:
            assert kin is not None and kin_mask is not None and prev_deg is not None
            if prev_mask is None:
                prev_mask = torch.ones_like(prev_deg)
            x = torch.cat([features, self._kin(kin, kin_mask, prev_deg, prev_mask)], dim=-1)
        if self.lstm is None:
            return x
        return F.linear(x, self.lstm.weight_ih_l0, self.lstm.bias_ih_l0)

    def step_chains(
        self, inputs: Tensor, state: tuple[Tensor, Tensor] | None
    ) -> tuple[Tensor, tuple[Tensor, Tensor] | None]:
        """A stream's LSTM kept as the chains its windows need: one frame's `step_input`
        (G,) stepped, in one batched cell, into each chain of `state` ((k, H) hidden and cell,
        oldest chain first) and into a new chain from a zero state. Returns the angle of the
        oldest chain (that of the window started there: `decode(...)[:, -1]` to float
        rounding, the LSTM run from a zero state as there) and the k + 1 chains; the caller
        drops the oldest once it spans a whole window. At batch 1 the per-call cost of each
        cell is most of the work, so one call a frame instead of a window's worth."""
        if self.lstm is None:
            return self._angle(inputs[None])[0], None
        zero = inputs.new_zeros(1, self.lstm.hidden_size)
        if state is None:
            h = c = zero
        else:
            h, c = torch.cat([state[0], zero]), torch.cat([state[1], zero])
        h, c = _lstm_cell(self.lstm, inputs.expand(h.shape[0], -1), h, c)
        return self._angle(h[:1])[0], (h, c)

    def _temporal(self, x: Tensor) -> Tensor:
        return self.lstm(x)[0] if self.lstm is not None else x

    # -- training -----------------------------------------------------------------------------

    def forward(self, batch: dict[str, Tensor], rollout: bool = False) -> dict[str, Tensor]:
        """A collated window-reader batch to angles (B, w) and the auxiliary outputs. A run batch
        (`WindowDataset.run_batch`: frames (F, ...) with `window_frames` (B, T)) encodes each
        frame once; its auxiliary outputs are per encoded frame, `encoded` (U,) naming those
        frames and `window_encoded` (B, w) the places of each window's frames among them."""
        if "window_frames" in batch:
            feats, out = self._encode_shared(batch)
        else:
            feats, out = self._encode_windows(batch)
        w = self.cfg.window
        if self.cfg.kinematics:
            steering = self.decode(
                feats,
                batch["kinematics"][:, -w:],
                batch["kinematics_mask"][:, -w:],
                batch["prev_steering"][:, -w:],
                batch.get("prev_steering_mask", torch.ones_like(batch["prev_steering"]))[:, -w:],
                rollout=rollout,
            )
        else:
            steering = self.decode(feats)
        if "mix_frames" in batch and self.segnet is not None:
            # a segmentation set's frames mixed into training (`train --seg-mix`): SegNet alone
            out["mix_seg_logits"] = self.segment(self.image_input(batch["mix_frames"]))[0]
        return {"steering": steering, **out}

    def _encode_windows(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, Tensor]]:
        """Frames (B, T, ...) of a window batch, each window's own: features (B, w, F)."""
        frames = batch["frames"]
        prev_frames = None
        if self.flownet is not None:
            prev_frames, frames = frames[:, :-1], frames[:, 1:]
            prev_frames = prev_frames.flatten(0, 1)
        w = self.cfg.window
        b, t = frames.shape[:2]
        flow_px = batch.get("flow")
        if flow_px is not None and self.cfg.flow == "dis":
            flow_px = flow_px[:, -w:].flatten(0, 1)
        else:
            flow_px = None
        enc = self.encode(frames.flatten(0, 1), flow_px, prev_frames)
        feats = enc.pop("features").view(b, t, -1)
        return feats, enc

    def _encode_shared(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, Tensor]]:
        """Frames (F, ...) of a run batch, each encoded once: features gathered per window."""
        places = batch["window_frames"]
        w = self.cfg.window
        current = places[:, -w:]
        encoded, inverse = torch.unique(current, sorted=True, return_inverse=True)
        pick = lambda x: x if _is_all(encoded, len(x)) else x[encoded]  # noqa: E731
        frames = batch["frames"]
        prev_frames = None
        if self.flownet is not None:  # the frame before each: column t - 1 of the same window
            before = torch.empty_like(encoded)
            before[inverse.flatten()] = places[:, -w - 1 : -1].flatten()
            prev_frames = frames[before]
        flow_px = batch.get("flow") if self.cfg.flow == "dis" else None
        enc = self.encode(pick(frames), None if flow_px is None else pick(flow_px), prev_frames)
        feats = rows_at(enc.pop("features"), inverse)
        enc["encoded"], enc["window_encoded"] = encoded, inverse
        return feats, enc


# 2x bilinear upsampling (align_corners=False, edges clamped) followed by a 5-tap stride-2
# convolution equals, along each axis, a 4-tap stride-1 convolution of the input padded by one
# edge sample: its tap d is sum_a UP[a + 3 - 2d] * w[a], i.e. UPSAMPLED_TAPS @ w.
_UP = (0.25, 0.75, 0.75, 0.25)  # the upsampling's transposed-convolution kernel
UPSAMPLED_TAPS = torch.tensor(
    [[_UP[a + 3 - 2 * d] if 0 <= a + 3 - 2 * d <= 3 else 0.0 for a in range(5)] for d in range(4)]
)


def _is_5x5_stride_2(conv: nn.Conv2d) -> bool:
    return conv.kernel_size == (5, 5) and conv.stride == (2, 2) and conv.padding == (0, 0)


def upsampled_conv(probs: Tensor, weight: Tensor, out_size: torch.Size) -> Tensor:
    """conv2d(upsample2x(probs), weight, stride=2) (bilinear, align_corners=False, weight
    (O, C, 5, 5), no padding), computed at the size of `probs`: the upsampling and the
    convolution are both linear, so they fold into one 4x4 convolution of the edge-padded maps
    with taps UPSAMPLED_TAPS @ weight @ UPSAMPLED_TAPS.T."""
    return folded_conv(probs, fold_upsampling(weight), out_size)


def fold_upsampling(weight: Tensor) -> Tensor:
    """The 4x4 taps `upsampled_conv` convolves with: UPSAMPLED_TAPS @ weight @ UPSAMPLED_TAPS.T."""
    taps = UPSAMPLED_TAPS.to(weight)
    return torch.einsum("da,ocab,eb->ocde", taps, weight, taps)


def folded_conv(probs: Tensor, folded: Tensor, out_size: torch.Size) -> Tensor:
    """`upsampled_conv` with its taps already folded (`fold_upsampling`)."""
    padded = F.pad(probs, (1, 1, 1, 1), mode="replicate")
    return F.conv2d(padded, folded)[..., : out_size[0], : out_size[1]]


def _lstm_step(
    lstm: nn.LSTM, x: Tensor, state: tuple[Tensor, Tensor] | None
) -> tuple[Tensor, tuple[Tensor, Tensor]]:
    """One time step (B, 1, I) of a one-layer `lstm`, written out with its own weights (gates
    i, f, g, o as torch orders them): what `lstm(x, state)` gives, without the per-call cost of
    the CPU's fused RNN kernel, which dominates at one step of a small batch."""
    x = x[:, 0]
    if state is None:
        h = c = x.new_zeros(x.shape[0], lstm.hidden_size)
    else:
        h, c = state[0][0], state[1][0]
    h, c = _lstm_cell(lstm, F.linear(x, lstm.weight_ih_l0, lstm.bias_ih_l0), h, c)
    return h[:, None], (h[None], c[None])


def _lstm_cell(lstm: nn.LSTM, projected: Tensor, h: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
    """One step of `lstm`'s cell from the input's projection (B, 4H) and the state (B, H)."""
    gates = projected + F.linear(h, lstm.weight_hh_l0, lstm.bias_hh_l0)
    i, f, g, o = gates.chunk(4, dim=1)
    c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
    h = torch.sigmoid(o) * torch.tanh(c)
    return h, c


def rows_at(x: Tensor, index: Tensor) -> Tensor:
    """`x[index]` for an integer tensor of row numbers, with a backward that repeats: indexing's
    backward sums a row taken more than once (a frame in several windows) on the CPU's threads
    by atomic adds, in an order that changes from run to run on a busy machine; index_select's
    sums them in index order."""
    return x.index_select(0, index.flatten()).unflatten(0, index.shape)


def _nhwc(x: Tensor) -> Tensor:
    """`x` stored channels-last: the same values, on which the CPU's convolutions of SegNet and
    the backbone (and their gradients) run faster than on NCHW."""
    return x.contiguous(memory_format=torch.channels_last)


def _is_all(encoded: Tensor, n: int) -> bool:
    """`encoded` (sorted, unique) is 0..n-1: every frame, in order."""
    return len(encoded) == n and (n == 0 or int(encoded[-1]) == n - 1)
