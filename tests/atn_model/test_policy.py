"""The policy's cached step (each frame's share of the decode kept for the windows it is in)
steers as the whole-window decode does, and its thread setting refuses nonsense."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from atn_model.config import ModelConfig
from atn_model.models import build_model
from atn_model.policy import Policy, Stepper, set_threads
from tests.fixtures.seeds import seed

CONFIGS = {
    "atn-base": ModelConfig(),
    "atn-window-5": ModelConfig(window=5),
    "no-lstm": ModelConfig(lstm=False),
    "no-kinematics": ModelConfig(kinematics=False),
    "nvidia": ModelConfig(model="nvidia"),
}


@pytest.fixture(autouse=True)
def one_thread():
    """Batch 1 at one thread, as `drive` runs it (and quick on a loaded machine)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _frames(n: int) -> list[np.ndarray]:
    """A textured scene sliding sideways, so flow and features change from frame to frame."""
    rng = np.random.default_rng(seed(0))
    base = rng.integers(0, 256, (160, 400, 3), dtype=np.uint8)
    return [np.ascontiguousarray(base[:, 4 * i : 4 * i + 320]) for i in range(n)]


def _kinematics(i: int) -> dict:
    """Speed always, the rest sometimes missing (as the drive server's telemetry has it)."""
    missing = i % 3 == 1
    return {
        "speed_mps": 8.0 + i,
        "accel_mps2": None if missing else 0.2 * i,
        "yaw_rate_dps": -1.5 * i,
        "curb_distance_m": None if missing else 0.3,
    }


def _model(cfg: ModelConfig) -> torch.nn.Module:
    torch.manual_seed(seed(0))
    model = build_model(cfg).eval()
    with torch.no_grad():  # angles of several degrees, so a tolerance means something
        for p in model.head.parameters():
            p.mul_(4.0)
    return model


def _drive(policy: Policy, frames: list[np.ndarray]) -> list[float]:
    out = []
    for i, frame in enumerate(frames):
        if i == 6:
            policy.reset()  # a new drive: window and previous steering start again
        out.append(policy(frame, _kinematics(i)))
    return out


@pytest.mark.parametrize("fused", [False, True], ids=["as-trained", "fused"])
@pytest.mark.parametrize("name", CONFIGS)
def test_cached_policy_steers_as_the_whole_window_decode(name, fused):
    """`drive`'s policy (cached steps, and batch norms folded) against evaluation's."""
    cfg = CONFIGS[name]
    model = _model(cfg)
    frames = _frames(10)
    plain, cached = Policy(model, cfg), Policy(model, cfg, cached=True, fused=fused)
    assert not plain.cached and cached.cached == (cfg.model == "atn")
    assert (cached.model is not model) == fused
    want, got = _drive(plain, frames), _drive(cached, frames)
    assert max(abs(a) for a in want) > 0.5
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_cached_stepper_without_previous_steering():
    cfg = CONFIGS["atn-base"]
    model = _model(cfg)
    rng = np.random.default_rng(seed(1))
    plain = Stepper(model, cfg, without_prev=True)
    cached = Stepper(model, cfg, without_prev=True, cached=True)
    for _ in range(6):
        feats = torch.from_numpy(rng.normal(size=model.feature_dim).astype(np.float32))
        kin = rng.normal(size=4).astype(np.float32)
        mask = np.array([1, 0, 1, 1], np.float32)
        assert cached.step(feats, kin, mask) == pytest.approx(
            plain.step(feats, kin, mask), abs=1e-4
        )


@pytest.mark.parametrize("bad", [0, -2])
def test_threads_must_be_positive(bad):
    with pytest.raises(ValueError, match="threads must be >= 1"):
        set_threads(bad)
    assert torch.get_num_threads() == 1
    opencv = cv2.getNumThreads()
    try:
        set_threads(2)
        assert torch.get_num_threads() == 2 and cv2.getNumThreads() == 2
        set_threads(1)
        assert torch.get_num_threads() == 1 and cv2.getNumThreads() == 1
    finally:
        cv2.setNumThreads(opencv)


def test_flow_made_on_its_own_thread_is_the_flow_evaluation_uses():
    """The policy makes each frame's DIS flow, and the backbone's first convolution of image
    and flow, on a second thread while SegNet runs: the features are those of `encode` given
    the flow between the same frames (zero flow for the first frame after a reset), bit for
    bit."""
    from atn_data.flow import DisFlow

    cfg = CONFIGS["atn-base"]
    model = _model(cfg)
    policy, dis = Policy(model, cfg, cached=True), DisFlow()
    assert model.folds_upsampling()  # the default ATN: encoded in parts
    frames = _frames(4)
    with torch.inference_mode():
        for i, frame in enumerate(frames):
            if i == 2:
                policy.reset()
            got = policy.encode(frame)
            flow = np.zeros((160, 320, 2), np.float32) if i in (0, 2) else dis(frames[i - 1], frame)
            x = torch.from_numpy(frame)[None]
            want = model.encode(x, torch.from_numpy(flow)[None])["features"][0]
            torch.testing.assert_close(got, want, rtol=0, atol=0)  # the same numbers
