"""The network a model config names, built in one place: the ATN and PilotNet both come from
here, so neither module imports the other to build it."""

from __future__ import annotations

from torch import nn

from atn_model.atn import ATN
from atn_model.config import ModelConfig
from atn_model.normalisation import Normalisation
from atn_model.nvidia import PilotNet


def build_model(cfg: ModelConfig, norm: Normalisation | None = None) -> nn.Module:
    """The network `cfg` names, its inputs normalised by `norm` (the paper-range default when
    None: a model not yet fitted to data)."""
    norm = norm if norm is not None else Normalisation()
    return PilotNet(cfg, norm) if cfg.model == "nvidia" else ATN(cfg, norm)
