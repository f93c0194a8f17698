"""Training recipe pieces: per-step weights, the position loss, tempo augmentation, dropout, corrections."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _data import require_data

from trajopt_nlp.checkpoint import load_checkpoint
from trajopt_nlp.data import Motion
from trajopt_nlp.dataset import hdm05_clips, load_resampled
from trajopt_nlp.kinematics.frames import KEY_FRAMES
from trajopt_nlp.kinematics.skeleton_fk import semantic_positions
from trajopt_nlp.kinematics.torch_fk import TorchSkeletonFK
from trajopt_nlp.model import GRUConfig, MotionGRU, wrapped_mse
from trajopt_nlp.training import TrainConfig, position_mse, step_weights, train, weighted_loss


def _windows(seed: int = 0, n: int = 40, t: int = 10, d: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Random-walk windows (errors of zero-velocity grow with the step) and an angular mask."""
    rng = np.random.default_rng(seed)
    w = np.cumsum(rng.normal(scale=0.05, size=(n, t, d)), axis=1)
    mask = np.zeros(d, dtype=bool)
    mask[3:] = True
    return w, mask


def test_step_weights_uniform_and_zero_velocity_normalised() -> None:
    w, mask = _windows()
    np.testing.assert_array_equal(step_weights(w, 4, mask, "uniform"), np.ones(6))
    zw = step_weights(w, 4, mask, "zerovel")
    assert zw.shape == (6,) and zw.sum() == pytest.approx(6.0)
    assert np.all(np.diff(zw) < 0)  # zero-velocity errors grow, so later steps weigh less
    # weight x zero-velocity MSE is the same at every step
    mse = ((w[:, 4:] - w[:, 3:4]) ** 2).mean(axis=(0, 2))
    np.testing.assert_allclose(zw * mse, np.full(6, (zw * mse)[0]), rtol=1e-12)
    with pytest.raises(ValueError, match="step_weighting"):
        step_weights(w, 4, mask, "linear")


def test_weighted_loss_with_uniform_weights_is_wrapped_mse() -> None:
    rng = np.random.default_rng(1)
    pred, target = (torch.as_tensor(rng.normal(scale=3.0, size=(5, 6, 8))) for _ in range(2))
    mask = torch.as_tensor(_windows()[1])
    torch.testing.assert_close(weighted_loss(pred, target, mask, torch.ones(6, dtype=torch.float64)),
                               wrapped_mse(pred, target, mask))
    # a weight on one step only counts that step
    one = torch.zeros(6, dtype=torch.float64)
    one[2] = 6.0
    torch.testing.assert_close(weighted_loss(pred, target, mask, one),
                               wrapped_mse(pred[:, 2:3], target[:, 2:3], mask))


def test_position_loss_matches_numpy_kinematics() -> None:
    """The training position loss equals the key-joint MSE computed with the numpy skeleton FK."""
    root = require_data("hdm05")
    m = load_resampled(hdm05_clips(root, ("bd",), ("grabHighR",))[:1], 24.0)[0]
    target = m.states[10:16][None]
    rng = np.random.default_rng(2)
    pred = target + rng.normal(scale=0.05, size=target.shape)
    weights = torch.as_tensor(rng.uniform(0.5, 1.5, size=6))
    fk = TorchSkeletonFK(m.skeleton, torch.float64)
    got = position_mse(fk, torch.as_tensor(pred), torch.as_tensor(target), weights).item()
    err = semantic_positions(m.skeleton, pred[0], KEY_FRAMES) - semantic_positions(m.skeleton, target[0], KEY_FRAMES)
    expected = float(((err ** 2).sum(-1).mean(-1) * weights.numpy()).mean())
    assert got == pytest.approx(expected, rel=1e-10)
    assert position_mse(fk, torch.as_tensor(target), torch.as_tensor(target), weights).item() == 0.0


def test_tempo_augmentation_keeps_exact_frames() -> None:
    root = require_data("hdm05")
    clip = hdm05_clips(root, ("bd",), ("grabHighR",))[:1]
    raw = load_resampled(clip, 120.0)[0].states
    plain = load_resampled(clip, 24.0, phases=True)
    fast = load_resampled(clip, 24.0, phases=True, speeds=(1.2,))
    slow = load_resampled(clip, 24.0, phases=True, speeds=(0.8,))
    assert len(plain) == 5 and len(fast) == 6 and len(slow) == 4  # 120 Hz replayed at 1.2x: every 6th frame
    np.testing.assert_array_equal(fast[1].states, raw[1::6])
    np.testing.assert_array_equal(slow[0].states, raw[0::4])
    assert all(f.fps == 24.0 for f in fast + slow) and "#speed1.2" in fast[0].source
    # a non-integer ratio resamples (slerp) instead of decimating; 1.1x is ~9 % shorter
    odd = load_resampled(clip, 24.0, speeds=(1.1,))[0]
    assert abs(len(odd) - len(plain[0]) / 1.1) <= 1.5
    with pytest.raises(ValueError, match="speeds"):
        load_resampled(clip, 24.0, speeds=(0.0,))


def test_dropout_is_training_only_and_corrections_rebuild_the_rollout() -> None:
    torch.manual_seed(0)
    d = 6
    m = MotionGRU(GRUConfig(d, 16, residual="damped", dropout=0.5)).double()
    obs = torch.randn(3, 5, d, dtype=torch.float64)
    m.eval()
    torch.testing.assert_close(m(obs, 4), m(obs, 4))
    plain = MotionGRU(GRUConfig(d, 16, residual="damped")).double()
    plain.load_state_dict(m.state_dict())
    torch.testing.assert_close(plain.eval()(obs, 4), m(obs, 4))  # eval: dropout is the identity
    m.train()
    torch.manual_seed(1)
    assert not torch.allclose(m(obs, 4), plain(obs, 4))
    # the returned corrections are what the decoder adds beyond its damped-velocity prior
    m.eval()
    h, x0, _, xp = m.prepare(obs)
    s, corr = m.decode(h, x0, 4, None, xp, return_corrections=True)
    alpha = m.damping()
    prev, cur = xp, x0
    for k in range(4):
        nxt = cur + alpha * (cur - prev) + m.out_scale * corr[:, k]
        torch.testing.assert_close(s[:, k], nxt)
        prev, cur = cur, nxt
    with pytest.raises(ValueError, match="dropout"):
        GRUConfig(d, dropout=1.0)


def test_tiny_training_run_with_the_full_recipe(tmp_path) -> None:
    """Damped residual, zero-velocity step weights, position loss, tempo augmentation, dropout, penalty."""
    root = require_data("hdm05")
    cfg = TrainConfig(data=str(root), actors=("bd",), classes=("grabHighR",), hidden_size=16, max_iters=160,
                      eval_every=40, patience=10, seed=3, observed_frames=12, predicted_frames=6,
                      residual="damped", step_weighting="zerovel", position_loss=1.0, speeds=(0.8, 1.0, 1.2),
                      dropout=0.2, correction_penalty=0.01)
    info = train(cfg, tmp_path / "tiny.pt", progress=False)
    hist = info["history"]
    assert hist["train"][-1] < hist["train"][0]
    assert info["best_val"] == min(hist["val"]) < hist["val"][0]  # validation improved, best one kept
    ck = load_checkpoint(tmp_path / "tiny.pt")
    assert ck.model.cfg.residual == "damped" and ck.model.cfg.dropout == 0.2
    assert ck.info["train_config"]["speeds"] == [0.8, 1.0, 1.2]
    alpha = ck.model.damping().detach().numpy()
    assert np.all((alpha > 0) & (alpha < 1)) and not np.allclose(alpha, 0.85)  # α was learned


def test_the_training_summary_names_the_kept_iteration_the_curves_and_overfitting(tmp_path) -> None:
    """The end of ``train``: the kept iteration of how many, why it stopped, where the loss curves are, and a hint
    where the training loss fell far below the validation loss (a user's 22x went without a word); the shipped
    model's own history gives no hint."""
    from pathlib import Path

    from trajopt_nlp.training import OVERFIT_RATIO, training_summary

    info = {"best_val": 0.0791, "best_iter": 1000, "stop_reason": "early_stop", "minutes": 4.0,
            "n_train_windows": 5000, "train_config": {"patience": 6},
            "history": {"iter": [500, 1000, 1500, 3966], "train": [0.05, 0.02, 0.01, 0.0036],
                        "val": [0.09, 0.0791, 0.08, 0.082]}}
    text = training_summary(info, Path("m.pt"))
    assert "at iteration 1000 of 3966 (kept; early stop: no better validation loss in 6 evaluations" in text
    assert "m.loss.png, m.history.json" in text and "22 times below" in text
    info["history"]["train"][-1] = info["best_val"] / OVERFIT_RATIO * 1.01
    assert "times below" not in training_summary(info, Path("m.pt"))
    shipped = load_checkpoint(Path(__file__).resolve().parents[1] / "models" / "hdm05_gru.pt").info
    assert "times below" not in training_summary(shipped, Path("m.pt"))


def test_window_statistics_in_chunks_are_those_of_all_windows_at_once() -> None:
    """Beyond ``STAT_CHUNK`` windows the normalisation and output scale are merged chunk by chunk; they equal
    ``normalisation`` / ``output_scale`` of the same transformed windows in one array, and one chunk is the old
    one-array computation itself."""
    from trajopt_nlp.canonical import canonicalize_windows
    from trajopt_nlp.dataset import WindowIndex, random_base_transform, sliding_windows
    from trajopt_nlp.demo import demo_motion
    from trajopt_nlp.training import normalisation, output_scale, window_statistics

    m = demo_motion().resample(24.0)
    motions = [m, Motion(m.skeleton, m.fps, m.states[::-1].copy(), "reversed")]
    cfg = TrainConfig(observed_frames=6, predicted_frames=4, seed=5)
    index = WindowIndex(motions, 10)
    np.testing.assert_array_equal(index.take(), sliding_windows(motions, 10))
    np.testing.assert_array_equal(index.take([3, 0]), sliding_windows(motions, 10)[[3, 0]])
    layout = m.skeleton.layout()
    rng = np.random.default_rng(cfg.seed + 2)
    parts = [canonicalize_windows(random_base_transform(index.take(np.arange(i, min(i + 7, len(index)))), rng,
                                                        cfg.max_shift), 5, cfg.canonical, layout)
             for i in range(0, len(index), 7)]
    full = np.concatenate(parts)
    mean, std = normalisation(full)
    got = window_statistics(index, cfg, layout, chunk=7)
    np.testing.assert_allclose(got[0], mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got[1], std, rtol=1e-10)
    np.testing.assert_allclose(got[2], output_scale(full, std), rtol=1e-10)
    # the step weights' windows come from all of them (the first chunk alone is the first clips only)
    picked = index.take(index.subset(4000, np.random.default_rng(cfg.seed + 4)))
    np.testing.assert_array_equal(got[3], canonicalize_windows(
        random_base_transform(picked, np.random.default_rng(cfg.seed + 5), cfg.max_shift), 5, cfg.canonical, layout))
    assert len(got[3]) == len(index)
    one = window_statistics(index, cfg, layout, chunk=len(index))
    whole = canonicalize_windows(random_base_transform(index.take(), np.random.default_rng(cfg.seed + 2),
                                                       cfg.max_shift), 5, cfg.canonical, layout)
    np.testing.assert_array_equal(one[0], normalisation(whole)[0])
    np.testing.assert_array_equal(one[3], whole)


def test_training_never_gathers_more_windows_than_a_chunk(tmp_path, monkeypatch) -> None:
    """Training on more windows than ``STAT_CHUNK`` (here made 50) gathers at most a chunk at a time: batches,
    statistics, validation and the Σ estimate (a data set of hours was copied window by window: 3.9 million
    windows of MoGaze's three hours would have been about 100 GB)."""
    import trajopt_nlp.stats as stats
    import trajopt_nlp.training as training
    from trajopt_nlp.dataset import WindowIndex

    require_data("hdm05")
    sizes = []
    take = WindowIndex.take

    def spy(self, idx=None):
        sizes.append(len(self) if idx is None else len(idx))
        return take(self, idx)

    monkeypatch.setattr(WindowIndex, "take", spy)
    monkeypatch.setattr(training, "STAT_CHUNK", 50)
    monkeypatch.setattr(training, "MAX_VAL_WINDOWS", 20)
    monkeypatch.setattr(training, "STEP_WEIGHT_WINDOWS", 40)
    monkeypatch.setattr(stats, "MAX_NOISE_WINDOWS", 30)
    cfg = TrainConfig(data=str(require_data("hdm05")), actors=("bd",), classes=("grabHighR",), hidden_size=16,
                      max_iters=20, eval_every=10, batch_size=16, observed_frames=12, predicted_frames=6)
    info = train(cfg, tmp_path / "chunked.pt", progress=False)
    assert info["n_train_windows"] > 500 and info["n_val_windows"] == 20
    assert max(sizes) <= 50 and sizes.count(16) >= 20
