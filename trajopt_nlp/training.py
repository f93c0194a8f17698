"""Train the seq2seq GRU on mocap (HDM05 train actors, or any folder of BVH / ASF+AMC files).

Run as ``trajopt-nlp train --out models/hdm05_gru.pt`` (or ``python -m trajopt_nlp.training --out ...``;
the source tree's ``python -m training.train`` is a thin script around :func:`main`);
on your own data ``trajopt-nlp train --data DIR --train-files 'subj*/*.bvh' [--val-files ...] --out M.pt
--max-minutes N`` (:func:`trajopt_nlp.dataset.training_clips`). Clips at any frame rate are resampled to
``--fps``; all clips must share one skeleton topology (bone lengths may differ per person). The
checkpoint stores the mean training skeleton, the config, the normalisation, the δ metric's process
noise and the plausibility statistics, so evaluation and prediction need no dataset. The training
skeleton's bone names must resolve the key frames (:data:`trajopt_nlp.kinematics.frames.FRAME_SCHEMES`).
``--device cuda`` (or ``auto``) trains on a GPU when torch sees one; the default recipe (batch 16,
one 128-unit GRU layer) is small, so the CPU is the default.

Recipe (the defaults; each choice was measured, see the README's model section):

* data: 1 s observed + 1 s predicted windows at 24 Hz, sliding by one frame; every 120→24 Hz
  decimation phase; tempo augmentation (clips replayed at 0.8x, 1x, 1.2x); a random yaw and
  horizontal shift of each whole window, then the canonical base frame of the last observed one
  (with the default ``yaw_translation`` frame the canonicalisation removes that yaw and shift
  again, so the random transform only matters for the ``none`` and ``translation`` frames);
  normalisation from the (augmented) training windows only;
* model: damped-velocity residual (α learned per DOF), dropout 0.3 on the decoder's start state
  and the output layer's input;
* loss: sampling-based (the decoder is fed its own outputs), the 2π wrap-around angle error plus
  20 x the key-joint position error (torch forward kinematics of the reference skeleton), each
  step divided by the better baseline's error there, so that no horizon is neglected;
* optimiser: Adam, lr 0.001 (the paper: 0.005), batch 16 (the paper's), gradient-norm clipping at
  5 (Martinez et al.), lr halved when the validation loss stalls, early stopping on a validation
  split of clips of the train actors (or ``--val-files``).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from trajopt_nlp.canonical import MODES, canonicalize_windows
from trajopt_nlp.checkpoint import save_checkpoint
from trajopt_nlp.data.skeleton import Bone, Skeleton
from trajopt_nlp.dataset import (
    TEST_ACTORS,
    TRAIN_ACTORS,
    WindowIndex,
    check_topology,
    default_data_root,
    load_resampled,
    random_base_transform,
    source_file,
    split_clips,
    training_clips,
    training_reader_options,
)
from trajopt_nlp.kinematics.frames import KEY_FRAMES, resolve_frames
from trajopt_nlp.kinematics.torch_fk import TorchSkeletonFK
from trajopt_nlp.model import RESIDUALS, GRUConfig, MotionGRU, check_model_fps, wrapped_error
from trajopt_nlp.stats import training_statistics

STEP_WEIGHTINGS = ("uniform", "zerovel", "baseline")
DEVICES = ("cpu", "cuda", "auto")
__all__ = ["DEVICES", "STEP_WEIGHTINGS", "TrainConfig", "mean_skeleton", "resolve_device", "split_clips", "train"]


@dataclass
class TrainConfig:
    data: str = str(default_data_root())
    actors: tuple[str, ...] = TRAIN_ACTORS
    classes: tuple[str, ...] | None = None  # None: all 11 classes
    train_files: tuple[str, ...] | None = None  # glob patterns relative to data (None: the HDM05 actors)
    val_files: tuple[str, ...] | None = None  # None: split val_fraction of the training clips off
    frame_map: str | None = None  # TOML frame map for skeletons no naming convention fits (kept in the checkpoint)
    units: str | float = "auto"  # BVH length unit (trajopt_nlp.data.bvh.read_bvh); ASF/AMC files ignore it
    up: str = "auto"  # BVH up axis: auto, y or z
    file_fps: float | None = None  # the files' frame rate where they do not carry one (AMC); None: as they say
    position_tolerance: float | None = None  # BVH: how far position channels may vary (m); None: the reader's
    root_position: str = "auto"  # BVH: the root's channels added to its OFFSET, or absolute (read_bvh)
    urdf: str | None = None  # humoro (MoGaze) .hdf5 files: their human URDF; None: a human.urdf beside them
    val_fraction: float = 0.15
    fps: float = 24.0
    observed_frames: int = 24
    predicted_frames: int = 24  # 1 s (the paper trains on 0.5 s; measured worse beyond it, see README)
    hidden_size: int = 128
    num_layers: int = 1
    batch_size: int = 16
    lr: float = 0.001  # the paper used 0.005 (with SGD); with Adam 0.005 overfit within ~500 iterations here
    grad_clip: float = 5.0
    max_iters: int = 30000
    max_minutes: float = 18.0
    eval_every: int = 500
    patience: int = 6  # evaluations without improvement before stopping
    lr_patience: int = 2  # evaluations without improvement before halving the lr
    max_shift: float = 1.0  # m, horizontal shift of the random base transform
    canonical: str = "yaw_translation"  # base frame the network sees (trajopt_nlp.canonical.MODES)
    scale_output: bool = True  # scale the decoder output by the typical one-frame change per DOF
    relative: bool = True  # the network sees states relative to the last observed frame
    residual: str = "damped"  # decoder residual: position (Martinez), velocity or damped (see README)
    damping_init: float = 0.85  # initial per-frame α of the damped residual
    step_weighting: str = "baseline"  # per-step loss normaliser: "uniform", "zerovel" or "baseline" (step_weights)
    position_loss: float = 20.0  # weight of the key-joint position MSE (m², torch FK) added to the angle loss
    correction_penalty: float = 0.0  # μ of μ·mean((W h + b)²): pulls the decoder toward its residual prior
    dropout: float = 0.3  # on the decoder start state and the output layer's input (training only)
    speeds: tuple[float, ...] = (0.8, 1.0, 1.2)  # tempo augmentation of the training clips (1.0: none)
    input_noise: float = 0.0  # std of Gaussian noise on the observed frames (normalised units)
    weight_decay: float = 0.0
    seed: int = 0
    threads: int = 1  # batch-16 GRU steps are too small to gain from more
    device: str = "cpu"  # "cpu", "cuda" or "auto" (cuda when torch sees a GPU)
    extra: dict = field(default_factory=dict)


def resolve_device(name: str) -> torch.device:
    """``cpu``, ``cuda`` (an error unless torch sees a GPU) or ``auto`` (cuda when available, else cpu)."""
    if name not in DEVICES:
        raise ValueError(f"device must be one of {DEVICES}, got {name!r}")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: torch sees no CUDA GPU (torch.cuda.is_available() is False; torch "
                         f"{torch.__version__}, built for CUDA {torch.version.cuda}); use --device cpu or auto")
    return torch.device(name)


def _geometry_key(skeleton: Skeleton) -> bytes:
    """The bone offsets and tips of ``skeleton`` (to the µm): equal for every clip of one person, whatever the
    file is called."""
    parts = [np.ravel(b.offset) for b in skeleton.bones]
    parts += [np.ravel(b.end_offset) for b in skeleton.bones if b.end_offset is not None]
    return (np.round(np.concatenate(parts), 6) + 0.0).tobytes()  # (+ 0.0: -0.0 and 0.0 are one length)


def mean_skeleton(skeletons: list[Skeleton], name: str) -> Skeleton:
    """A reference skeleton with the mean bone geometry of the given skeletons, which must share one
    topology (:meth:`Skeleton.topology_difference`: bones, parents, DOF and rest frames; the first one's
    axes and DOF order are kept)."""
    ref = skeletons[0]
    for s in skeletons[1:]:
        diff = ref.topology_difference(s)
        if diff:
            raise ValueError(f"training skeletons differ in structure ({s.name} vs {ref.name}): {diff}")
    bones = []
    for i, b in enumerate(ref.bones):
        others = [s.bones[i] for s in skeletons]
        ends = [o.end_offset for o in others if o.end_offset is not None]
        bones.append(Bone(b.name, b.parent, np.mean([o.offset for o in others], axis=0), b.axis, b.dofs,
                          b.limits, None if not ends else np.mean(ends, axis=0)))
    maps = {repr(s.frame_map) for s in skeletons}
    if len(maps) > 1:
        raise ValueError("training skeletons carry different frame maps; load every clip with the same one")
    return Skeleton(name, tuple(bones), "mean of " + ", ".join(s.name for s in skeletons), ref.frame_map)


#: The smallest per-DOF standard deviation of the normalisation, and output scale of the decoder (normalised units).
NORM_FLOOR, OUTPUT_SCALE_FLOOR = 1e-2, 1e-3
#: Training windows put through the random base transform and the canonical frame at once for the normalisation
#: and output scale (more: in chunks of this many, with the same random draws); HDM05's train actors give 27106.
STAT_CHUNK = 30_000
#: Validation windows evaluated at each check (more: a seeded random subset of this many).
MAX_VAL_WINDOWS = 20_000
#: Windows the step weights are estimated from when the training windows are more than a chunk (a seeded choice
#: from all of them; :func:`step_weights` itself uses at most 4000).
STEP_WEIGHT_WINDOWS = 4000


def window_statistics(windows: WindowIndex, cfg: TrainConfig, layout, chunk: int = STAT_CHUNK
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """(mean, std, output scale or None, canonical windows for :func:`step_weights`) of the training windows,
    each in a random base transform (seed ``cfg.seed + 2``) and its canonical frame. Up to ``chunk`` windows
    in one array, as :func:`normalisation` and :func:`output_scale` take them (and all of them go to the step
    weights, which draw their own subset); beyond, chunk by chunk (the same random draws in both passes): the
    mean and variance merged exactly (Chan et al.), the output scale from the mean squared one-frame change, so
    memory stays that of one chunk, and the step weights get a seeded choice of windows from all of them."""
    ref = cfg.observed_frames - 1

    def chunks():
        rng = np.random.default_rng(cfg.seed + 2)
        for i in range(0, len(windows), chunk):
            w = windows.take(np.arange(i, min(i + chunk, len(windows))))
            yield canonicalize_windows(random_base_transform(w, rng, cfg.max_shift), ref, cfg.canonical, layout)

    if len(windows) <= chunk:
        (canon,) = chunks()
        mean, std = normalisation(canon)
        return mean, std, (output_scale(canon, std) if cfg.scale_output else None), canon
    picked = windows.take(windows.subset(STEP_WEIGHT_WINDOWS, np.random.default_rng(cfg.seed + 4)))
    sample = canonicalize_windows(random_base_transform(picked, np.random.default_rng(cfg.seed + 5), cfg.max_shift),
                                  ref, cfg.canonical, layout)
    n, mean, m2 = 0, np.zeros(windows.dim), np.zeros(windows.dim)
    for canon in chunks():
        flat = canon.reshape(-1, canon.shape[-1])
        k, mu = len(flat), flat.mean(axis=0)
        delta = mu - mean
        m2 += ((flat - mu) ** 2).sum(axis=0) + delta ** 2 * n * k / (n + k)
        mean += delta * k / (n + k)
        n += k
    std = np.maximum(np.sqrt(m2 / n), NORM_FLOOR)
    if not cfg.scale_output:
        return mean, std, None, sample
    sq, count = np.zeros(windows.dim), 0
    for canon in chunks():
        d = np.diff(canon, axis=1).reshape(-1, canon.shape[-1]) / std
        sq += (d ** 2).sum(axis=0)
        count += len(d)
    return mean, std, np.maximum(np.sqrt(sq / count), OUTPUT_SCALE_FLOOR), sample


def normalisation(windows: np.ndarray, floor: float = NORM_FLOOR) -> tuple[np.ndarray, np.ndarray]:
    flat = windows.reshape(-1, windows.shape[-1])
    return flat.mean(axis=0), np.maximum(flat.std(axis=0), floor)


def output_scale(windows: np.ndarray, std: np.ndarray, floor: float = OUTPUT_SCALE_FLOOR) -> np.ndarray:
    """Per-DOF RMS one-frame change in normalised units (the decoder's output scale)."""
    d = np.diff(windows, axis=1).reshape(-1, windows.shape[-1]) / std
    return np.maximum(np.sqrt((d ** 2).mean(axis=0)), floor)


def step_weights(windows: np.ndarray, observed: int, angular_mask: np.ndarray, mode: str,
                 fk: TorchSkeletonFK | None = None, max_windows: int = 4000) -> np.ndarray:
    """Per-step loss weights [T] that sum to T.

    ``"uniform"``: all ones (the plain sampling-based loss). ``"zerovel"``: each predicted step's error
    is divided by the mean squared error of zero-velocity at that step (training windows), so short
    horizons, where errors are small, count as much as long ones. ``"baseline"``: divided by the
    smaller of the zero- and constant-velocity errors there (the better baseline at each step).
    Errors are wrapped state errors, or key-joint position errors when ``fk`` is given (on a seeded
    subset of at most ``max_windows`` windows).
    """
    t = windows.shape[1] - observed
    if mode == "uniform":
        return np.ones(t)
    if mode not in STEP_WEIGHTINGS:
        raise ValueError(f"step_weighting must be one of {STEP_WEIGHTINGS}, got {mode!r}")
    if len(windows) > max_windows:
        windows = windows[np.random.default_rng(0).choice(len(windows), max_windows, replace=False)]
    w_t = torch.as_tensor(windows)
    future, last = w_t[:, observed:], w_t[:, observed - 1:observed]
    mask = torch.as_tensor(angular_mask)

    def mse(pred: torch.Tensor) -> np.ndarray:
        if fk is None:
            return wrapped_error(pred, future, mask).pow(2).mean(dim=(0, 2)).numpy()
        err = fk.positions(pred, KEY_FRAMES) - fk.positions(future, KEY_FRAMES)
        return err.pow(2).sum(-1).mean(dim=(0, 2)).numpy()

    with torch.no_grad():
        err = mse(last.expand_as(future))
        if mode == "baseline":
            v = last - w_t[:, observed - 2:observed - 1]
            err = np.minimum(err, mse(last + torch.arange(1, t + 1, dtype=v.dtype)[None, :, None] * v))
    w = 1.0 / np.maximum(err, 1e-12)
    return w * t / w.sum()


def weighted_loss(pred: torch.Tensor, target: torch.Tensor, angular_mask: torch.Tensor,
                  weights: torch.Tensor) -> torch.Tensor:
    """Wrapped MSE with per-step weights (``weights`` [T], mean 1: uniform weights give ``wrapped_mse``)."""
    return (wrapped_error(pred, target, angular_mask).pow(2).mean(dim=(0, 2)) * weights).mean()


def position_mse(fk: TorchSkeletonFK, pred: torch.Tensor, target: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Step-weighted mean squared error (m²) of the key joints' positions (the evaluation's joints)."""
    with torch.no_grad():
        p_true = fk.positions(target, KEY_FRAMES)
    return ((fk.positions(pred, KEY_FRAMES) - p_true).pow(2).sum(-1).mean(dim=(0, 2)) * weights).mean()


def prediction_loss(model: MotionGRU, pred: torch.Tensor, target: torch.Tensor, weights: torch.Tensor,
                    fk: TorchSkeletonFK, cfg: TrainConfig) -> torch.Tensor:
    """The training objective without regularisers: step-weighted wrapped angle MSE + position MSE."""
    loss = weighted_loss(pred, target, model.angular_mask, weights)
    if cfg.position_loss > 0:
        loss = loss + cfg.position_loss * position_mse(fk, pred, target, weights)
    return loss


def evaluate_loss(model: MotionGRU, windows: torch.Tensor, cfg: TrainConfig, weights: torch.Tensor,
                  fk: TorchSkeletonFK, batch: int = 512) -> float:
    """:func:`prediction_loss` over validation windows (what early stopping watches)."""
    model.eval()
    tot, n = 0.0, 0
    with torch.no_grad():
        for i in range(0, len(windows), batch):
            w = windows[i:i + batch]
            pred = model(w[:, :cfg.observed_frames], cfg.predicted_frames)
            tot += prediction_loss(model, pred, w[:, cfg.observed_frames:], weights, fk, cfg).item() * len(w)
            n += len(w)
    model.train()
    return tot / n


def plot_curves(history: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(history["iter"], history["train"], label="train (running mean)")
    ax.plot(history["iter"], history["val"], label="validation")
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss: step-weighted angle + position MSE")
    ax.set_title(history.get("title", "GRU training"))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def train(cfg: TrainConfig, out: Path, overwrite: bool = False, progress: bool = True) -> dict:
    """Train, save the best-validation checkpoint to ``out`` and its loss curves beside it."""
    if set(cfg.actors) & set(TEST_ACTORS):
        raise ValueError(f"refusing to train on test actors {sorted(set(cfg.actors) & set(TEST_ACTORS))}")
    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass --overwrite to replace it")
    check_model_fps(cfg.fps)  # before the clips are loaded
    device = resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    rng = np.random.default_rng(cfg.seed)
    t_start = time.time()

    files = bool(cfg.train_files)
    train_clips, val_clips = training_clips(cfg.data, list(cfg.train_files or ()) or None,
                                            list(cfg.val_files or ()) or None, actors=cfg.actors,
                                            classes=cfg.classes, val_fraction=cfg.val_fraction, seed=cfg.seed)
    length = cfg.observed_frames + cfg.predicted_frames
    with training_reader_options(cfg):
        train_m = load_resampled(train_clips, cfg.fps, phases=True, speeds=tuple(cfg.speeds),
                                 frame_map=cfg.frame_map)
        val_m = load_resampled(val_clips, cfg.fps, phases=False, frame_map=cfg.frame_map)
    check_topology(train_m + val_m, "training and validation clips")
    train_w = WindowIndex(train_m, length)  # gathered per batch: hours of mocap are never copied window by window
    ref = cfg.observed_frames - 1
    skeletons = {}  # one per body geometry: per HDM05 actor, per subject of a BVH folder (file names may repeat)
    for m in train_m:
        skeletons.setdefault(_geometry_key(m.skeleton), m.skeleton)
    ref_skeleton = mean_skeleton(list(skeletons.values()), "train_mean" if files else "hdm05_train_mean")
    frames = resolve_frames(ref_skeleton)
    missing = [f for f in KEY_FRAMES if f not in frames.frames]
    if missing:
        raise ValueError(f"the training skeleton ({source_file(train_m[0])}) lacks the key frames {missing}: "
                         + frames.missing_message(missing[0]))
    layout = ref_skeleton.layout()
    val_i = WindowIndex(val_m, length)
    val_w = canonicalize_windows(random_base_transform(val_i.take(val_i.subset(MAX_VAL_WINDOWS,
                                                                              np.random.default_rng(cfg.seed + 3))),
                                                       np.random.default_rng(cfg.seed + 1), cfg.max_shift),
                                 ref, cfg.canonical, layout)
    mean, std, out_scale, canon_train = window_statistics(train_w, cfg, layout, STAT_CHUNK)

    mcfg = GRUConfig(state_dim=layout.dim, hidden_size=cfg.hidden_size, num_layers=cfg.num_layers, fps=cfg.fps,
                     observed_frames=cfg.observed_frames, predicted_frames=cfg.predicted_frames,
                     canonical=cfg.canonical, relative=cfg.relative,
                     residual=cfg.residual, damping_init=cfg.damping_init, dropout=cfg.dropout)
    model = MotionGRU(mcfg, mean, std, layout.angular_mask(), out_scale).to(device)
    fk = TorchSkeletonFK(ref_skeleton, torch.float32, device)
    weights = torch.as_tensor(step_weights(canon_train, cfg.observed_frames, layout.angular_mask(),
                                           cfg.step_weighting,
                                           TorchSkeletonFK(ref_skeleton) if cfg.position_loss > 0 else None),
                              dtype=torch.float32, device=device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    val_t = torch.as_tensor(val_w, dtype=torch.float32, device=device)
    title = (f"GRU training on {len(train_clips)} clips of {cfg.data}" if files
             else "GRU training on HDM05 (train actors)")
    history: dict[str, list] = {"iter": [], "train": [], "val": [], "lr": [], "minutes": []}
    best = (math.inf, None, 0)
    bad_evals, lr_bad = 0, 0
    running = []
    stop_reason = "max_iters"
    bar = tqdm(range(1, cfg.max_iters + 1), desc=f"train ({device.type})", disable=not progress, dynamic_ncols=True)
    for it in bar:
        idx = rng.integers(0, len(train_w), size=cfg.batch_size)
        batch = random_base_transform(train_w.take(idx), rng, cfg.max_shift)
        batch = torch.as_tensor(canonicalize_windows(batch, ref, cfg.canonical, layout), dtype=torch.float32,
                                device=device)
        obs = batch[:, :cfg.observed_frames]
        if cfg.input_noise > 0:
            obs = obs + cfg.input_noise * model.std * torch.randn_like(obs)
        h, x0, offset, x_prev = model.prepare(obs)
        pred_n, corr = model.decode(h, x0, cfg.predicted_frames, None, x_prev, return_corrections=True)
        pred = model.denormalize(pred_n + offset[:, None])
        loss = prediction_loss(model, pred, batch[:, cfg.observed_frames:], weights, fk, cfg)
        if cfg.correction_penalty > 0:
            loss = loss + cfg.correction_penalty * corr.pow(2).mean()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        running.append(loss.item())
        out_of_time = (time.time() - t_start) / 60 >= cfg.max_minutes  # evaluate now and stop, not at the next
        if it % cfg.eval_every == 0 or it == cfg.max_iters or out_of_time:
            val = evaluate_loss(model, val_t, cfg, weights, fk)
            minutes = (time.time() - t_start) / 60
            history["iter"].append(it)
            history["train"].append(float(np.mean(running)))
            history["val"].append(val)
            history["lr"].append(opt.param_groups[0]["lr"])
            history["minutes"].append(minutes)
            running = []
            bar.set_postfix(train=f"{history['train'][-1]:.4g}", val=f"{val:.4g}", lr=f"{history['lr'][-1]:.2g}",
                            budget=f"{minutes:.1f}/{cfg.max_minutes:g} min")  # the ETA counts --max-iters
            if val < best[0]:
                best = (val, {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}, it)
                bad_evals, lr_bad = 0, 0
            else:
                bad_evals += 1
                lr_bad += 1
                if lr_bad >= cfg.lr_patience:
                    for g in opt.param_groups:
                        g["lr"] *= 0.5
                    lr_bad = 0
            if bad_evals >= cfg.patience:
                stop_reason = "early_stop"
                break
            if out_of_time or minutes >= cfg.max_minutes:
                stop_reason = "time_budget"
                break
    bar.close()
    model = model.cpu()
    model.load_state_dict(best[1])
    info = {
        "train_config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
        "train_clips": [str(Path(c.path).name) for c in train_clips],
        "val_clips": [str(Path(c.path).name) for c in val_clips],
        "clip_selection": "files" if files else "hdm05",
        # resolved paths: evaluation refuses test files the model was trained or validated on
        "train_files": [str(Path(c.path).resolve()) for c in train_clips],
        "val_files": [str(Path(c.path).resolve()) for c in val_clips],
        "device": device.type,
        "n_train_windows": int(len(train_w)),
        "n_val_windows": int(len(val_w)),  # evaluated at each check: at most MAX_VAL_WINDOWS of
        "n_val_windows_total": int(len(val_i)),
        "best_val": float(best[0]),
        "best_iter": int(best[2]),
        "stop_reason": stop_reason,
        "minutes": (time.time() - t_start) / 60,
        "history": history,
    }
    if not files:
        info["data_licence"] = "HDM05, CC BY-SA 3.0 (Müller et al., Tech. Rep. CG-2007-2, Universität Bonn, 2007)"
    # the δ metric's process noise and the plausibility ranges, on the training clips (trajopt_nlp.stats)
    with training_reader_options(cfg):  # as the training read them (a BVH that needed --units needs it here too)
        stat_m = load_resampled(train_clips, cfg.fps, phases=True, frame_map=cfg.frame_map)
    noise, stats = training_statistics(model.eval(), stat_m,
                                       f"{len(train_clips)} training clips, every decimation phase")
    save_checkpoint(out, model, ref_skeleton, info, overwrite=overwrite, noise=noise, stats=stats)
    plot_curves({**history, "title": title}, out.with_suffix(".loss.png"))
    out.with_suffix(".history.json").write_text(json.dumps(info, indent=1))
    return info


def _model_fps(text: str) -> float:
    """``--fps``: checked when parsed, before any clip is loaded."""
    try:
        return check_model_fps(float(text))
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from e


def build_parser(p: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = p or argparse.ArgumentParser(prog="trajopt-nlp train", description=__doc__.splitlines()[0])
    d = TrainConfig()
    p.add_argument("--out", required=True, type=Path, help="checkpoint path to write (.pt)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing checkpoint")
    p.add_argument("--data", default=d.data,
                   help="data folder: HDM05's actor folders (default ../shared/data/hdm05), or any folder of "
                        ".bvh / .asf+.amc files chosen with --train-files")
    p.add_argument("--train-files", nargs="+", default=None, metavar="GLOB",
                   help="training files: glob patterns relative to --data, '**' recursive (e.g. 'subj*/*.bvh'); "
                        "default: the HDM05 train actors bd, bk, dg")
    p.add_argument("--val-files", nargs="+", default=None, metavar="GLOB",
                   help="validation files for early stopping (patterns relative to --data); default: a seeded "
                        f"{d.val_fraction:g} of the training clips")
    p.add_argument("--device", choices=DEVICES, default=d.device,
                   help="cpu, cuda (an error without a GPU) or auto (cuda when torch sees a GPU)")
    p.add_argument("--frame-map", default=None, metavar="MAP.toml",
                   help="TOML map of semantic frames to the clips' bones, for skeletons no naming convention fits "
                        "(see trajopt_nlp.kinematics.frames); stored in the checkpoint")
    from trajopt_nlp.cli import add_reader_arguments

    add_reader_arguments(p)
    p.add_argument("--hidden-size", type=int, default=d.hidden_size)
    p.add_argument("--num-layers", type=int, default=d.num_layers)
    p.add_argument("--fps", type=_model_fps, default=d.fps,
                   help=f"the model's frame rate, a multiple of 8 Hz (default {d.fps:g}); clips of any rate are "
                        "resampled to it")
    p.add_argument("--observed-frames", type=int, default=d.observed_frames,
                   help=f"frames the model observes, at --fps (default {d.observed_frames}: 1 s at 24 Hz; give 32 "
                        "for 1 s at 32 Hz)")
    p.add_argument("--predicted-frames", type=int, default=d.predicted_frames,
                   help=f"frames it learns to predict, at --fps (default {d.predicted_frames})")
    p.add_argument("--batch-size", type=int, default=d.batch_size, help=f"windows per step (default {d.batch_size})")
    p.add_argument("--lr", type=float, default=d.lr, help=f"Adam's learning rate (default {d.lr:g})")
    p.add_argument("--grad-clip", type=float, default=d.grad_clip, help=f"gradient norm clip (default {d.grad_clip:g})")
    p.add_argument("--max-iters", type=int, default=d.max_iters,
                   help=f"training steps at most (default {d.max_iters}; the progress bar counts them)")
    p.add_argument("--max-minutes", type=float, default=d.max_minutes,
                   help=f"wall-clock budget in minutes, loading the clips included (default {d.max_minutes:g}); "
                        "training stops at whichever of --max-iters and this comes first")
    p.add_argument("--eval-every", type=int, default=d.eval_every)
    p.add_argument("--patience", type=int, default=d.patience)
    p.add_argument("--classes", nargs="*", default=None, help="motion classes (default: all)")
    p.add_argument("--canonical", choices=MODES, default=d.canonical,
                   help="base frame the network sees: none (world, as the paper), translation, yaw_translation")
    p.add_argument("--lr-patience", type=int, default=d.lr_patience)
    p.add_argument("--no-scale-output", action="store_true", help="plain Martinez output layer (no per-DOF scale)")
    p.add_argument("--absolute", action="store_true", help="the network sees absolute (not relative) states")
    p.add_argument("--step-weighting", choices=STEP_WEIGHTINGS, default=d.step_weighting,
                   help="per-step loss weights: uniform, or normalised by zero-velocity's (or the better "
                        "baseline's) error at each step")
    p.add_argument("--position-loss", type=float, default=d.position_loss,
                   help="weight of the key-joint position loss (forward kinematics) beside the angle loss")
    p.add_argument("--correction-penalty", type=float, default=d.correction_penalty,
                   help="weight of the squared decoder corrections (shrinks the GRU toward its residual prior)")
    p.add_argument("--dropout", type=float, default=d.dropout)
    p.add_argument("--speeds", type=float, nargs="+", default=list(d.speeds),
                   help="tempo augmentation: replay training clips at these speed factors (e.g. 0.8 1 1.2)")
    p.add_argument("--input-noise", type=float, default=d.input_noise)
    p.add_argument("--residual", choices=RESIDUALS, default=d.residual)
    p.add_argument("--damping-init", type=float, default=d.damping_init)
    p.add_argument("--weight-decay", type=float, default=d.weight_decay)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--threads", type=int, default=d.threads)
    p.add_argument("--no-progress", action="store_true")
    return p


def run(args: argparse.Namespace) -> int:
    cfg = TrainConfig(data=args.data, hidden_size=args.hidden_size, num_layers=args.num_layers, fps=args.fps,
                      observed_frames=args.observed_frames, predicted_frames=args.predicted_frames,
                      batch_size=args.batch_size, lr=args.lr, grad_clip=args.grad_clip, max_iters=args.max_iters,
                      max_minutes=args.max_minutes, eval_every=args.eval_every, patience=args.patience,
                      classes=tuple(args.classes) if args.classes else None, seed=args.seed,
                      canonical=args.canonical, lr_patience=args.lr_patience,
                      scale_output=not args.no_scale_output, relative=not args.absolute,
                      input_noise=args.input_noise, weight_decay=args.weight_decay, residual=args.residual,
                      damping_init=args.damping_init, step_weighting=args.step_weighting,
                      speeds=tuple(args.speeds), dropout=args.dropout,
                      correction_penalty=args.correction_penalty, position_loss=args.position_loss,
                      threads=args.threads, device=args.device,
                      train_files=tuple(args.train_files) if args.train_files else None,
                      val_files=tuple(args.val_files) if args.val_files else None,
                      frame_map=str(args.frame_map) if args.frame_map else None, units=args.units, up=args.up,
                      file_fps=args.file_fps, position_tolerance=args.position_tolerance,
                      root_position=args.root_position, urdf=str(Path(args.urdf).resolve()) if args.urdf else None)
    info = train(cfg, args.out, overwrite=args.overwrite, progress=not args.no_progress)
    print(training_summary(info, Path(args.out)))
    return 0


#: A final training loss this many times below the best validation loss is called out: the model fits its training
#: clips far better than held-out ones (the shipped model's ratio at its best iteration is 1.7).
OVERFIT_RATIO = 5.0
STOP_REASONS = {"early_stop": "early stop: no better validation loss in {patience} evaluations",
                "time_budget": "time budget", "max_iters": "iteration budget"}


def training_summary(info: dict, out: Path) -> str:
    """What ``train`` prints at the end: the kept (best-validation) iteration and why training stopped, where the
    loss curves are, and a hint where the training loss fell far below the validation loss."""
    hist, cfg = info.get("history", {}), info.get("train_config", {})
    why = STOP_REASONS.get(info["stop_reason"], info["stop_reason"]).format(patience=cfg.get("patience", "?"))
    last = hist["iter"][-1] if hist.get("iter") else info["best_iter"]
    lines = [f"saved {out}: best validation loss {info['best_val']:.5g} at iteration {info['best_iter']} of {last} "
             f"(kept; {why}; {info['minutes']:.1f} min)",
             f"loss curves: {out.with_suffix('.loss.png')}, {out.with_suffix('.history.json')}"]
    train_loss = hist["train"][-1] if hist.get("train") else None
    if train_loss is not None and train_loss * OVERFIT_RATIO < info["best_val"]:
        lines.append(f"the training loss fell to {train_loss:.3g}, {info['best_val'] / train_loss:.0f} times below the "
                     "best validation loss: the model fits its training clips far better than the held-out ones; "
                     "more, or more varied, training clips help more than more time "
                     f"({info.get('n_train_windows', '?')} training windows)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
