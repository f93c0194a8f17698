"""The torch GRU: shapes, residual, δ causality, gradients through the feedback, checkpoints, training."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _data import require_data

from trajopt_nlp.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from trajopt_nlp.data.skeleton import Bone, Skeleton
from trajopt_nlp.model import GRUConfig, MotionGRU, wrapped_error, wrapped_mse


def tiny_skeleton() -> Skeleton:
    return Skeleton("tiny", (
        Bone("hip", None, np.zeros(3), dofs=("x", "y", "z"), end_offset=np.array([0, 0, -0.4])),
        Bone("knee", "hip", np.array([0, 0, -0.4]), dofs=("x",), end_offset=np.array([0, 0, -0.4])),
    ))


def make_model(d: int = 10, h: int = 16, layers: int = 1, seed: int = 0, **cfg) -> MotionGRU:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    mask = np.zeros(d, dtype=bool)
    mask[3:] = True
    return MotionGRU(GRUConfig(d, h, layers, **cfg), rng.normal(size=d), rng.uniform(0.5, 2.0, size=d),
                     mask).double()


def test_shapes_and_config_validation():
    m = make_model(layers=2)
    obs = torch.randn(3, 7, 10, dtype=torch.float64)
    assert m(obs, 5).shape == (3, 5, 10)
    assert m.encode(m.normalize(obs)).shape == (2, 3, 16)
    for fps in (25, 30, float("inf"), float("nan"), 0):
        with pytest.raises(ValueError, match="multiple of 8"):
            GRUConfig(10, fps=fps)
    from trajopt_nlp.training import build_parser

    with pytest.raises(SystemExit):  # refused when parsed, before any clip is loaded; inf too (was OverflowError)
        build_parser().parse_args(["--fps", "inf", "--out", "m.pt"])
    assert build_parser().parse_args(["--fps", "32", "--out", "m.pt"]).fps == 32.0
    with pytest.raises(ValueError, match="observed must be"):
        m(torch.randn(3, 7, 9, dtype=torch.float64), 5)
    with pytest.raises(ValueError, match="delta must be"):
        m(obs, 5, torch.zeros(3, 4, 10, dtype=torch.float64))


def test_residual_connection_matches_hand_computation():
    m = make_model()
    obs = torch.randn(2, 6, 10, dtype=torch.float64)
    obs_n = m.normalize(obs)
    h = m.encode(obs_n)
    h1 = m.cells[0](obs_n[:, -1], h[0])
    expected = obs_n[:, -1] + m.out(h1)
    got = m.decode(h, obs_n[:, -1], 1)[:, 0]
    torch.testing.assert_close(got, expected)
    # with zero output weights the model is exactly zero-velocity
    with torch.no_grad():
        m.out.weight.zero_()
        m.out.bias.zero_()
    torch.testing.assert_close(m(obs, 4), obs[:, -1:].expand(-1, 4, -1))


@pytest.mark.parametrize("relative", [True, False])
def test_damped_residual_is_damped_velocity_extrapolation(relative: bool):
    """With zero output weights a damped model extrapolates the last velocity with factor α per frame."""
    m = make_model(residual="damped", damping_init=0.8, relative=relative)
    alpha = m.damping()
    torch.testing.assert_close(alpha, torch.full((10,), 0.8, dtype=torch.float64))
    assert m.damping_logit.requires_grad  # learned with the rest
    with torch.no_grad():
        m.out.weight.zero_()
        m.out.bias.zero_()
    obs = torch.randn(2, 6, 10, dtype=torch.float64)
    v = obs[:, -1] - obs[:, -2]
    steps = torch.arange(1, 5, dtype=torch.float64)
    # in normalised units the steps are v, α v, α² v, ... (the first step continues v in full)
    expected = obs[:, -1:] + (0.8 ** (steps - 1)).cumsum(0)[None, :, None] * v[:, None]
    torch.testing.assert_close(m(obs, 4), expected)
    with pytest.raises(ValueError, match="damping_init"):
        GRUConfig(10, residual="damped", damping_init=1.0)
    with pytest.raises(ValueError, match="residual must be"):
        GRUConfig(10, residual="accel")


def test_delta_changes_later_steps_only():
    m = make_model()
    obs = torch.randn(1, 6, 10, dtype=torch.float64)
    base = m(obs, 8)
    delta = torch.zeros(1, 8, 10, dtype=torch.float64)
    delta[0, 3, 2] = 0.3
    pert = m(obs, 8, delta)
    diff = (pert - base).abs().amax(dim=-1)[0]
    assert torch.all(diff[:3] == 0)
    assert torch.all(diff[3:] > 1e-6)
    # at the perturbed step the change is exactly δ (in raw units: δ * std)
    torch.testing.assert_close(pert[0, 3, 2] - base[0, 3, 2], 0.3 * m.std[2])


def test_gradients_reach_delta_through_the_feedback():
    m = make_model()
    obs = torch.randn(1, 6, 10, dtype=torch.float64)
    delta = torch.zeros(1, 8, 10, dtype=torch.float64, requires_grad=True)
    out = m(obs, 8, delta)
    out[0, -1, 5].backward()  # last step only
    g = delta.grad[0]
    # every earlier δ influences the last step through the fed-back outputs, not only δ_T
    assert torch.all(g[:-1].abs().sum(dim=-1) > 1e-8)
    # central finite difference of an early δ entry
    eps = 1e-6
    d1 = torch.zeros(1, 8, 10, dtype=torch.float64)
    d1[0, 1, 4] = eps
    with torch.no_grad():
        fd = (m(obs, 8, d1)[0, -1, 5] - m(obs, 8, -d1)[0, -1, 5]) / (2 * eps)
    assert abs(fd.item() - g[1, 4].item()) < 1e-6 * max(1.0, abs(fd.item()))


def test_wrapped_error_wraps_angles_only():
    mask = torch.tensor([False, True])
    pred = torch.tensor([[2 * np.pi + 0.1, 2 * np.pi + 0.1]])
    target = torch.tensor([[0.0, 0.0]])
    err = wrapped_error(pred, target, mask)
    torch.testing.assert_close(err, torch.tensor([[2 * np.pi + 0.1, 0.1]]))
    assert wrapped_mse(pred, target, mask).item() == pytest.approx(((2 * np.pi + 0.1) ** 2 + 0.01) / 2, rel=1e-5)


def test_determinism():
    a, b = make_model(seed=3), make_model(seed=3)
    obs = torch.randn(2, 6, 10, dtype=torch.float64)
    torch.testing.assert_close(a(obs, 6), b(obs, 6), rtol=0, atol=0)


def test_checkpoint_round_trip_and_mismatch(tmp_path):
    sk = tiny_skeleton()
    d = sk.layout().dim
    torch.manual_seed(0)
    m = MotionGRU(GRUConfig(d, 8), np.arange(d, dtype=float), np.ones(d), sk.layout().angular_mask())
    path = save_checkpoint(tmp_path / "m.pt", m, sk, {"note": "test"})
    with pytest.raises(FileExistsError):
        save_checkpoint(path, m, sk)
    ck = load_checkpoint(path)
    obs = torch.randn(1, 5, d)
    torch.testing.assert_close(ck.model(obs, 4), m.eval()(obs, 4))
    assert ck.info["note"] == "test" and ck.layout.to_dict() == sk.layout().to_dict()
    assert ck.skeleton.same_structure(sk)
    ck.check_skeleton(sk)
    other = Skeleton("other", (sk.bones[0], Bone("knee", "hip", np.zeros(3), dofs=("x", "z"))))
    with pytest.raises(CheckpointError, match="state layout"):
        ck.check_skeleton(other)
    # model of another dimension cannot be saved with this skeleton
    with pytest.raises(CheckpointError):
        save_checkpoint(tmp_path / "bad.pt", MotionGRU(GRUConfig(d + 1, 8)), sk)
    (tmp_path / "corrupt.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="that torch.load can read safely"):
        load_checkpoint(tmp_path / "corrupt.pt")
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")


def test_tiny_training_run_loss_goes_down(tmp_path):
    root = require_data("hdm05")
    from trajopt_nlp.training import TrainConfig, train

    cfg = TrainConfig(data=str(root), actors=("bd",), classes=("grabHighR",), hidden_size=32, max_iters=240,
                      eval_every=80, patience=10, seed=1, observed_frames=12, predicted_frames=6)
    info = train(cfg, tmp_path / "tiny.pt", progress=False)
    hist = info["history"]
    assert hist["train"][-1] < hist["train"][0]
    assert info["best_val"] == min(hist["val"]) < hist["val"][0]  # validation improved, best one kept
    assert (tmp_path / "tiny.loss.png").stat().st_size > 5000
    ck = load_checkpoint(tmp_path / "tiny.pt")
    assert ck.info["train_config"]["actors"] == ["bd"]
    assert not set(ck.info["train_clips"]) & set(ck.info["val_clips"])
    with pytest.raises(ValueError, match="test actors"):
        train(TrainConfig(data=str(root), actors=("mm",)), tmp_path / "x.pt", progress=False)
