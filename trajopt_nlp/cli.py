"""``trajopt-nlp`` command line: one argparse sub-command per task.

To add a sub-command, write ``_add_<name>(parser)`` (its arguments) and ``_run_<name>(args) -> int``
and append one :class:`Command` to :data:`COMMANDS`; import heavy modules (torch, casadi) inside
``_run_<name>`` so ``show`` and ``--help`` stay fast. Expected failures (missing or corrupt files, bad
values) end in a one-line message on stderr and exit status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from trajopt_nlp.data.errors import MotionFileError

#: Exit status for a usage error or a bad input file (argparse uses 2 as well).
EXIT_USAGE = 2
#: ``predict``'s PNG when no output is named (never replacing a file: see :func:`_free_path`)
DEFAULT_PREDICT_PNG = "prediction.png"

#: Exceptions that mean "bad input", reported in one line; anything else is a bug and keeps its traceback.
USER_ERRORS: tuple[type[BaseException], ...] = (MotionFileError, FileNotFoundError, FileExistsError,
                                                IsADirectoryError, PermissionError, ValueError, IndexError)


@dataclass(frozen=True)
class Command:
    """A sub-command: its name, one-line help, argument setup and implementation."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


# ----------------------------------------------------------------------------- show


def _frame_list(text: str) -> list[int]:
    try:
        frames = [int(t) for t in text.split(",") if t.strip()]
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"expected comma-separated frame numbers, got {text!r}") from e
    if not frames:
        raise argparse.ArgumentTypeError("no frame numbers given")
    return frames


def _frame_rate(text: str) -> float:
    """``--file-fps``: :func:`~trajopt_nlp.data.motion.check_fps`, checked when parsed."""
    from trajopt_nlp.data.motion import check_fps

    try:
        return check_fps(float(text), "--file-fps")
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from e


#: What matplotlib writes by the name's suffix (a name without one would get ".png" appended, elsewhere).
IMAGE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg", ".eps", ".ps", ".tif", ".tiff", ".webp")


def _path_with_suffix(*suffixes: str) -> Callable[[str], Path]:
    """An argparse type: a path whose suffix is one of ``suffixes``, checked before any work is done."""
    def parse(text: str) -> Path:
        path = Path(text)
        if path.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(f"{text!r}: give a file name ending in {', '.join(suffixes)}")
        return path
    return parse


_image_path = _path_with_suffix(*IMAGE_SUFFIXES)


def _units(text: str) -> str | float:
    """``--units``: a unit name (checked by the BVH reader) or a number of metres per file unit."""
    try:
        return float(text)
    except ValueError:
        return text


def add_reader_arguments(p: argparse.ArgumentParser) -> None:
    """``--units`` and ``--up``: how BVH files are read (:func:`trajopt_nlp.data.bvh.read_bvh`), for every
    command that reads motion files (``train`` too, from :func:`trajopt_nlp.training.build_parser`)."""
    p.add_argument("--units", type=_units, default="auto",
                   help="BVH length unit: auto, m, cm, mm, inch, cmu or metres per unit (default: auto, from the "
                        "rest pose's size; ASF/AMC files give their own)")
    p.add_argument("--up", choices=("auto", "y", "z"), default="auto",
                   help="BVH up axis (default: auto, from the rest pose, else the first frame)")
    p.add_argument("--file-fps", type=_frame_rate, default=None, metavar="HZ",
                   help="frame rate of the motion files, for AMC files that do not carry one (default: their "
                        ":SAMPLES-PER-SECOND line, an HDM05 name's _120, else 120 Hz with a warning); for BVH "
                        "files it replaces their Frame Time")
    p.add_argument("--position-tolerance", type=float, default=None, metavar="M",
                   help="BVH: how far (m) position channels below the root may vary around their mean before the "
                        "file is refused (default 0.02)")
    p.add_argument("--root-position", choices=("auto", "offset+channels", "channels"), default="auto",
                   help="BVH: the root's position channels added to its OFFSET (the BVH definition), or its "
                        "absolute position (Blender's exporter); auto: absolute where the OFFSET is raised and "
                        "only that reading puts the body's lowest point at the floor, with a warning")
    p.add_argument("--urdf", type=Path, default=None, metavar="URDF",
                   help="humoro (MoGaze) .hdf5 files: their human URDF (humoro's humoro/data/human.urdf; default: a "
                        "human.urdf beside the files or in the two folders above)")


def _bvh_options(args: argparse.Namespace) -> dict:
    """:func:`~trajopt_nlp.data.bvh.read_bvh`'s options from :func:`add_reader_arguments`' arguments."""
    opts = {"units": args.units, "up": args.up, "root_position": args.root_position}
    if args.urdf is not None:
        opts["urdf"] = args.urdf
    if args.position_tolerance is not None:
        opts["position_tolerance"] = args.position_tolerance
    return opts


def _add_frame_map(p: argparse.ArgumentParser) -> None:
    """``--frame-map``, shared by the commands that read a motion file (``--frames`` is show's frame list)."""
    p.add_argument("--frame-map", type=Path, default=None, metavar="MAP.toml",
                   help="TOML map of semantic frames to the file's bones, for skeletons no naming convention fits "
                        "([frames] right_wrist = \"RWrist\"; see trajopt_nlp.kinematics.frames)")


def _add_show(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path,
                   help="motion file: .amc (with its .asf), .bvh, or .hdf5 (humoro/MoGaze, with its URDF)")
    p.add_argument("--out", type=_image_path, required=True,
                   help="PNG (or .pdf, .svg, ...) to write; the key joints of the shown frames are printed")
    p.add_argument("--frames", type=_frame_list, default=None,
                   help="comma-separated frame indices, e.g. 0,60,120 (default: 4 evenly spaced)")
    p.add_argument("--asf", type=Path, default=None, help="ASF skeleton for an AMC (default: found beside it)")
    add_reader_arguments(p)
    p.add_argument("--title", default=None, help="figure title (default: the file name)")
    _add_frame_map(p)


def _run_show(args: argparse.Namespace) -> int:
    from trajopt_nlp.data import load_motion
    from trajopt_nlp.plotting import plot_skeleton_frames

    motion = load_motion(args.file, asf=args.asf, fps=args.file_fps, frame_map=args.frame_map,
                         **_bvh_options(args))
    out = plot_skeleton_frames(motion, args.frames, args.out, title=args.title)
    print(f"wrote {out} ({len(motion)} frames at {motion.fps:g} Hz)")
    # the key joints of the shown frames, in the world frame goals are given in (metres, Z up)
    from trajopt_nlp.kinematics import KEY_FRAMES, resolve_frames, world_positions
    from trajopt_nlp.plotting import shown_frames

    idx = shown_frames(len(motion), args.frames)
    names = [f for f in KEY_FRAMES if f in resolve_frames(motion.skeleton).frames]
    pos = world_positions(motion.skeleton, motion.states[idx], names)
    print("key joints, world metres (x, y, z; Z up), at the frames shown:")
    for i, p in zip(idx, pos, strict=True):
        print(f"  frame {i} (t = {i / motion.fps:.2f} s): "
              + ", ".join(f"{n} [{q[0]:.3f}, {q[1]:.3f}, {q[2]:.3f}]" for n, q in zip(names, p, strict=True)))
    return 0


# ----------------------------------------------------------------------------- train


def _add_train(p: argparse.ArgumentParser) -> None:
    from trajopt_nlp.training import build_parser as train_parser

    train_parser(p)


def _run_train(args: argparse.Namespace) -> int:
    from trajopt_nlp.training import run

    return run(args)


# ----------------------------------------------------------------------------- evaluate


def _add_evaluate(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="eval_set", choices=("all", "reaching"), default="all",
                   help="all: every test clip; reaching: the reach windows (Table I): HDM05's right-hand reaches, "
                        "or with --test-files every reach the general arrival rule finds")
    p.add_argument("--data", type=Path, default=None,
                   help="data folder: HDM05's actor folders (default ../shared/data/hdm05), or any folder of "
                        ".bvh / .asf+.amc files chosen with --test-files")
    p.add_argument("--test-files", nargs="+", default=None, metavar="GLOB",
                   help="test files: glob patterns relative to --data, '**' recursive; default: the HDM05 test "
                        "actors mm, tr")
    p.add_argument("--hand", choices=("right", "left"), default="right",
                   help="reaching only: whose wrist reaches (left needs --test-files; HDM05's reaches are right-hand)")
    p.add_argument("--model", type=Path, default=None, help="checkpoint (default: the shipped model)")
    p.add_argument("--json", type=Path, default=None, help="results JSON to write")
    p.add_argument("--markdown", type=Path, default=None, help="results markdown table to write")
    p.add_argument("--figure", type=_image_path, default=None, help="reaching only: Figure-3-style PNG to write")
    p.add_argument("--solver", default=None, help="reaching only: solver for the 'ours' row")
    p.add_argument("--no-ablations", action="store_true",
                   help="reaching only: just the main rows (zerovel, constvel, gru, ours, interp, minjerk)")
    p.add_argument("--goal-inference", action="store_true",
                   help="reaching only: also infer each window's goal among it and 3 distractors rotated by "
                        "+-60 and 180 degrees about the body's vertical axis (goal_inference in the JSON)")


def _run_evaluate(args: argparse.Namespace) -> int:
    from trajopt_nlp.checkpoint import load_checkpoint
    from trajopt_nlp.dataset import default_data_root
    from trajopt_nlp.evaluate import evaluate_all, markdown_table, write_results

    data = args.data or default_data_root()
    if args.eval_set == "all":
        ck = load_checkpoint(args.model)
        res = evaluate_all(ck, data, test_files=args.test_files)
        if args.test_files:
            used = len(res["clips"]) - len(res["clips_too_short"])
            short = (f" ({len(res['clips_too_short'])} of {len(res['clips'])} left out, shorter than "
                     f"{res['observed_s'] + res['predicted_s']:g} s)" if res["clips_too_short"] else "")
            title = f"Unconditioned prediction on {res['n_windows']} windows of {used} test files{short} in {data}"
        else:
            title = "Unconditioned prediction on all test-actor clips (mm, tr)"
        write_results(res, args.json, args.markdown, title)
        print(markdown_table(res, title))
        return 0
    from trajopt_nlp.table1 import run_reaching

    return run_reaching(args)


def _add_evaluate_reading(p: argparse.ArgumentParser) -> None:
    """evaluate's arguments plus how its files are read (``--units``, ``--up``)."""
    _add_evaluate(p)
    add_reader_arguments(p)


def _trained_urdf(urdf: Path | None, info: dict) -> Path | str | None:
    """``--urdf``, else the URDF the model was trained with (its training config), where that file still exists:
    test files of a humoro-trained model are read on the body it was trained on."""
    trained = info.get("train_config", {}).get("urdf")
    if urdf is None and trained and Path(trained).is_file():
        return trained
    return urdf


def _run_evaluate_reading(args: argparse.Namespace) -> int:
    """:func:`_run_evaluate` with ``--units``/``--up`` (and ``--urdf``, else the model's) applied to every clip it
    loads."""
    from trajopt_nlp.checkpoint import load_checkpoint
    from trajopt_nlp.dataset import reader_options
    from trajopt_nlp.predictor import each_warning_once

    if args.urdf is None and args.model is not None:
        args.urdf = _trained_urdf(None, load_checkpoint(args.model).info)

    with reader_options(args.units, args.up, args.file_fps, args.position_tolerance, args.root_position,
                        args.urdf), \
            each_warning_once():
        return _run_evaluate(args)


# ----------------------------------------------------------------------------- predict


def _add_predict(p: argparse.ArgumentParser) -> None:
    from trajopt_nlp.terms import DEFAULT_FLOOR_SLACK, obstacle_help  # the shapes' registry

    p.add_argument("file", type=Path, nargs="?", default=None,
                   help="observed motion (.amc/.bvh/.hdf5); default: the shipped demo, 1 s of a person stepping to a "
                        "shelf and reaching (HDM05, CC BY-SA 3.0; trajopt_nlp/demo/README.md)")
    p.add_argument("--model", type=Path, default=None, help="checkpoint (default: the shipped model)")
    p.add_argument("--asf", type=Path, default=None, help="ASF skeleton for an AMC (default: found beside it)")
    p.add_argument("--start", type=float, default=None,
                   help="prediction start time in the file, seconds (default: after the model's observed frames, "
                        "1 s in, or the clip's end when it is shorter; for the demo its end)")
    p.add_argument("--goal", type=float, nargs=3, metavar=("X", "Y", "Z"), default=None,
                   help="goal of the hand in world metres (default: the true wrist position one --horizon later "
                        "when the file has it, else a hand-over point in front of the shoulder: 0.8 arm lengths ahead, "
                        "20 degrees up)")
    p.add_argument("--goals", type=float, nargs="+", metavar="X Y Z", default=None,
                   help="several candidate goals (three numbers each): predicts for each and infers which one the "
                        "person reaches for (goal_probabilities in the JSON); the PNG shows the most probable")
    p.add_argument("--goal-box", type=float, nargs=6, metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"), default=None,
                   help="a goal region: the hand ends anywhere in this axis-aligned box (world metres, two opposite "
                        "corners in any order; Z0 = Z1 for a table top), at the point the GRU reaches most cheaply "
                        "(goal_region in the JSON)")
    p.add_argument("--tau", type=float, default=None,
                   help="temperature of the goal posterior P ∝ exp(-V/τ) (default: 3.16, chosen on the train "
                        "actors)")
    p.add_argument("--no-goal", action="store_true", help="only the unconditioned GRU prediction")
    p.add_argument("--obstacle", nargs="+", action="append", default=None, metavar="KIND",
                   help=f"an obstacle every body point keeps --margin from, world metres: {obstacle_help()}; "
                        "repeatable")
    p.add_argument("--margin", type=float, default=None, help="obstacle margin in metres (default 0.05)")
    p.add_argument("--joint-limits", action="store_true",
                   help="keep every joint within its limits: the union of the skeleton's ASF limits (1-/2-DOF "
                        "bones) and the training range stored in the model (widened by 10 %% of its width), "
                        "widened to contain the last observed pose")
    p.add_argument("--upright", type=float, default=None, metavar="DEG",
                   help="keep what the reaching hand holds upright: its direction that points up at the last "
                        "observed frame stays within DEG degrees of the vertical")
    p.add_argument("--floor", action="store_true",
                   help=f"keep the feet out of the floor: no ankle goes more than {100 * DEFAULT_FLOOR_SLACK:g} cm "
                        "below the lowest ankle observed, at any step (the goal alone may pull the body down with "
                        "the hand)")
    p.add_argument("--hand", choices=("right", "left"), default="right", help="whose wrist reaches (default: right)")
    from trajopt_nlp.solvers import SOLVERS

    p.add_argument("--solver", default=None, metavar="SOLVER",
                   help=f"one of {', '.join(SOLVERS)}, torch-lbfgs, torch-gauss-newton (default: "
                        "gauss-newton-anderson; with obstacles, --joint-limits, --upright or --floor newton, an "
                        "augmented Lagrangian; ipopt or fatrop take those as hard constraints)")
    p.add_argument("--lam", type=float, default=None, help="goal weight λ of V (default: the predictor's, 1e5)")
    p.add_argument("--constraint", choices=("penalty", "hard"), default="penalty",
                   help="penalty (default): the goal term λ‖φ(s_T) − p*‖² in V; hard: min ‖δ‖² subject to "
                        "reaching the goal exactly")
    p.add_argument("--metric", default=None,
                   help="metric of ‖δ‖²: identity, diagonal or learned (default: the predictor's, chosen on the "
                        "train actors' reaches)")
    p.add_argument("--ramp", type=float, default=None, help="time profile γ of the δ metric (default: the predictor's)")
    p.add_argument("--precision", choices=("auto", "double"), default="auto",
                   help="auto (default): the Gauss-Newton solve of the goal term takes float32 weight products, "
                        "everything else float64; double: float64 everywhere")
    p.add_argument("--horizon", type=float, default=1.0, help="seconds to predict (default: 1)")
    p.add_argument("--out", type=_image_path, default=None,
                   help=f"PNG (or .pdf, .svg, ...) to write (default, when no other output is asked for: "
                        f"{DEFAULT_PREDICT_PNG} in the current folder, or the first free prediction-N.png: an existing "
                        "file is never replaced unless you name it here)")
    p.add_argument("--gif", type=_path_with_suffix(".gif"), default=None,
                   help="also write an animated GIF: the observed, then the predicted frames")
    p.add_argument("--json", type=Path, default=None, help="write the prediction as JSON")
    p.add_argument("--bvh", type=_path_with_suffix(".bvh"), default=None,
                   help="also write the observed frames followed by the prediction as a BVH file (the model's fps; "
                        "a BVH input's unit, up axis and root name, so its model reads it back; else cm, Y up), for "
                        "Blender, MotionBuilder and the like")
    add_reader_arguments(p)
    _add_frame_map(p)


def _free_path(path: Path) -> Path:
    """``path``, or the first ``stem-N.suffix`` beside it that does not exist (a default never replaces a file)."""
    n, cand = 0, path
    while cand.exists() or cand.is_symlink():
        n += 1
        cand = path.with_name(f"{path.stem}-{n}{path.suffix}")
    return cand


def _same_file(a: Path, b: Path) -> bool:
    """The same file: one resolved path (symbolic links), or one inode (hard links)."""
    if a.resolve() == b.resolve():
        return True
    try:
        return a.exists() and b.exists() and a.samefile(b)
    except OSError:
        return False


def _refuse_overwriting_inputs(outputs: list[Path | None], inputs: list[Path | None]) -> None:
    """An output that is one of the input files, or another output, would destroy it: refuse."""
    given = [p for p in inputs if p is not None]
    seen: list[Path] = []
    for out in (o for o in outputs if o is not None):
        if any(_same_file(out, p) for p in given):
            raise ValueError(f"{out} is an input file; choose another output path (nothing you gave is overwritten)")
        if any(_same_file(out, o) for o in seen):
            raise ValueError(f"{out} is given for two outputs; choose one path per output")
        seen.append(out)


def _predict_inputs(args: argparse.Namespace) -> list[Path | None]:
    """Every file ``predict`` reads: the motion (the shipped demo without one) and its ASF, the
    checkpoint (the shipped one without --model), the frame map."""
    from trajopt_nlp.checkpoint import default_model_path
    from trajopt_nlp.data.asf_amc import find_asf
    from trajopt_nlp.demo import DEMO_AMC, DEMO_ASF

    motion = args.file if args.file is not None else DEMO_AMC
    asf = args.asf
    if args.file is None:
        asf = DEMO_ASF
    elif asf is None and motion.suffix.lower() == ".amc":
        try:
            asf = find_asf(motion)
        except FileNotFoundError:
            asf = None  # the reader will say so
    return [motion, asf, args.model or default_model_path(), args.frame_map]


def _run_predict(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from trajopt_nlp.data import load_motion
    from trajopt_nlp.predictor import DEFAULT_LAMBDA, Predictor

    if args.out is None and not (args.gif or args.json or args.bvh):
        args.out = _free_path(Path(DEFAULT_PREDICT_PNG))
    _refuse_overwriting_inputs([args.out, args.gif, args.json, args.bvh], _predict_inputs(args))
    pred = Predictor.load(args.model, precision=args.precision)
    args.urdf = _trained_urdf(args.urdf, pred.ck.info)
    fps = pred.fps
    n_obs = pred.model.cfg.observed_frames
    steps = int(round(args.horizon * fps)) if np.isfinite(args.horizon) else 0
    if steps < 1:
        raise ValueError(f"--horizon {args.horizon:g} s: predict at least one frame (1/{fps:g} s = {1 / fps:.3f} s) "
                         f"at the model's {fps:g} Hz")
    if args.file is None:
        from trajopt_nlp.demo import ATTRIBUTION, demo_motion

        raw = demo_motion()
        if args.frame_map is not None:
            from trajopt_nlp.data import with_frame_map

            raw = with_frame_map(raw, args.frame_map)
        motion = raw.resample(fps)
        k_default = len(motion)  # all of it observed
        name = f"demo clip ({ATTRIBUTION})"
    else:
        raw = load_motion(args.file, asf=args.asf, fps=args.file_fps, frame_map=args.frame_map,
                         **_bvh_options(args))
        motion = raw.resample(fps)
        k_default = min(n_obs, len(motion))  # the model's observed frames, or the whole clip when shorter
        name = str(args.file)
    if args.start is not None and not math.isfinite(args.start):
        raise ValueError(f"--start must be a time in the clip in seconds, got {args.start}")
    k = int(round(args.start * fps)) if args.start is not None else k_default
    if len(motion) < 2:
        raise ValueError(f"{name}: {len(raw)} frames ({raw.duration:.3f} s at {raw.fps:g} Hz) give {len(motion)} frame "
                         f"at the model's {fps:g} Hz; a prediction needs at least 2 observed frames "
                         f"({1 / fps:.3f} s)")
    if not 2 <= k <= len(motion):
        raise ValueError(f"--start {args.start:g} s is outside the clip: the prediction starts after at least 2 "
                         f"observed frames ({2 / fps:.3f} s at {fps:g} Hz) and at most at the clip's end "
                         f"({len(motion) / fps:.2f} s)")
    first = max(0, k - n_obs)
    observed = motion.states[first:k]
    skeleton = pred.model_skeleton(motion.skeleton)
    truth = motion.states[k:k + steps] if k + steps <= len(motion) else None
    rates = (f"{k - first} frames at the model's {fps:g} Hz" if abs(raw.fps - fps) < 1e-9 else
             f"{k - first} frames at the model's {fps:g} Hz, resampled from the file's {raw.fps:g} Hz")
    source = f"{name}, {first / fps:.2f}-{(k - 1) / fps:.2f} s ({rates})"
    from trajopt_nlp.terms import DEFAULT_MARGIN, Floor, Obstacle, Upright, term_summaries

    obstacles = [Obstacle.parse(tokens) for tokens in (args.obstacle or [])]
    if args.margin is not None and not obstacles:
        raise ValueError("--margin is the obstacles' margin: give --obstacle too")
    if args.tau is not None and args.goals is None:
        raise ValueError("--tau is the goal posterior's temperature: give --goals too")
    margin = DEFAULT_MARGIN if args.margin is None else args.margin
    terms = [] if args.upright is None else [Upright(max_tilt_deg=args.upright)]  # on the --hand that reaches
    if args.floor:
        terms.append(Floor())
    goals = None
    asked = [name for name, v in (("--goal", args.goal is not None), ("--goals", args.goals is not None),
                                  ("--goal-box", args.goal_box is not None), ("--no-goal", args.no_goal)) if v]
    if len(asked) > 1:
        raise ValueError(f"give one of --goal, --goals, --goal-box, --no-goal (got {' and '.join(asked)})")
    if args.goals is not None:
        if len(args.goals) % 3 or not args.goals:
            raise ValueError(f"--goals takes three numbers per goal (x y z), got {len(args.goals)} numbers")
        goals = np.reshape(args.goals, (-1, 3))
    goal = None
    if goals is None and args.goal_box is None and not args.no_goal:
        if args.goal is not None:
            goal = np.asarray(args.goal, dtype=float)
        elif truth is not None:
            goal = pred.key_joint_positions(skeleton, truth[-1:])["right_wrist" if args.hand == "right"
                                                                 else "left_wrist"][0]
        else:
            goal = pred.default_goal(observed, skeleton, args.hand)
    kw = dict(hand=args.hand, solver=args.solver, skeleton=skeleton,
              lam=DEFAULT_LAMBDA if args.lam is None else args.lam, constraint=args.constraint,
              horizon_s=args.horizon, metric=args.metric, ramp=args.ramp, obstacles=obstacles, margin=margin,
              joint_limits=args.joint_limits, terms=terms)
    goal_set = region = None
    if goals is not None:
        from trajopt_nlp.goal_inference import DEFAULT_TAU, predict_goal_set

        goal_set = predict_goal_set(pred, observed, goals, DEFAULT_TAU if args.tau is None else args.tau, **kw)
        result = goal_set.best
    elif args.goal_box is not None:
        from trajopt_nlp.goal_region import GoalBox, predict_goal_region

        region = predict_goal_region(pred, observed, GoalBox.from_corners(args.goal_box), **kw)
        result = region.prediction
    else:
        result = pred.predict(observed, goal=goal, **kw)
    print(f"observed: {source}")
    if goal_set is not None:
        print(goal_set.summary())
        print("most probable goal:")
    if region is not None:
        print(region.summary())
    print(result.summary())
    for line in term_summaries(result.extra):
        print(line)
    from trajopt_nlp.plotting import plot_prediction, write_prediction_gif

    if args.out is not None:
        plot_prediction(skeleton, observed, result, truth, args.out)
        print(f"wrote {args.out}")
    if args.gif:
        write_prediction_gif(skeleton, observed, result, truth, args.gif)
        print(f"wrote {args.gif}")
    if args.bvh:
        from trajopt_nlp.data import Motion
        from trajopt_nlp.data.bvh import export_convention, write_bvh

        args.bvh.parent.mkdir(parents=True, exist_ok=True)
        # a BVH input's unit, up axis and root name: the model that read it reads the export back
        style = (export_convention(args.file, skeleton.bone_names, args.units, args.up)
                 if args.file is not None and args.file.suffix.lower() == ".bvh" else {})
        write_bvh(args.bvh, Motion(skeleton, fps, np.concatenate([observed, result.states]),
                                   f"{source}, then {len(result.states)} predicted frames"), **style)
        print(f"wrote {args.bvh} ({len(observed)} observed + {len(result.states)} predicted frames at {fps:g} Hz"
              + (f", {style['up'].upper()} up like the input)" if style else ", cm, Y up)"))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        out = goal_set.to_dict() if goal_set is not None else region.to_dict() if region is not None else \
            result.to_dict()
        args.json.write_text(json.dumps(out, indent=1))
        print(f"wrote {args.json}")
    return 0 if result.status in ("solved", "unconditioned") else 1


# ----------------------------------------------------------------------------- bench


def _add_bench(p: argparse.ArgumentParser) -> None:
    from trajopt_nlp.benchmark import add_arguments

    add_arguments(p)


def _run_bench(args: argparse.Namespace) -> int:
    from trajopt_nlp.benchmark import run

    return run(args)


# ----------------------------------------------------------------------------- registry

#: All sub-commands, in ``--help`` order. Add new ones here (train, evaluate, predict, bench, ...).
COMMANDS: list[Command] = [
    Command("show", "plot a motion file's skeleton at a few frames into a PNG", _add_show, _run_show),
    Command("predict", "predict the next second, optionally reaching a hand goal (the main job)", _add_predict,
            _run_predict),
    Command("train", "train the GRU motion model on your clips (--data DIR --train-files GLOB) or HDM05's train "
                     "actors", _add_train, _run_train),
    Command("evaluate", "evaluate a model on test files (--test-files GLOB) or HDM05's test actors, unconditioned "
                        "or reaching; JSON + markdown tables", _add_evaluate_reading, _run_evaluate_reading),
    Command("bench", "benchmark the solvers on test-actor windows (JSON + markdown)", _add_bench, _run_bench),
]


def build_parser(commands: Sequence[Command] | None = None) -> argparse.ArgumentParser:
    """The top-level parser with one sub-parser per :class:`Command`."""
    parser = argparse.ArgumentParser(
        prog="trajopt-nlp", description="Goal-conditioned human motion prediction: a GRU motion model and a hand "
        "goal solved as an NLP. Reads BVH and ASF/AMC mocap; 'trajopt-nlp COMMAND --help' for each command.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for cmd in COMMANDS if commands is None else commands:
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.help)
        cmd.add_arguments(p)
        p.set_defaults(_run=cmd.run)
    return parser


class _WarningPrinter(logging.Handler):
    """Prints the library's warnings (e.g. too few observed frames, varying BVH position channels) on
    stderr in the CLI's format; looks ``sys.stderr`` up per message, so redirections apply."""

    def emit(self, record: logging.LogRecord) -> None:
        print(f"trajopt-nlp: warning: {record.getMessage()}", file=sys.stderr)


def _print_library_warnings() -> None:
    """Attach :class:`_WarningPrinter` to the ``trajopt_nlp`` logger once (records still propagate)."""
    logger = logging.getLogger("trajopt_nlp")
    if not any(isinstance(h, _WarningPrinter) for h in logger.handlers):
        handler = _WarningPrinter(logging.WARNING)
        logger.addHandler(handler)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``trajopt-nlp`` and ``python -m trajopt_nlp``; returns the exit status."""
    _print_library_warnings()
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "_run", None) is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return int(args._run(args) or 0)
    except BrokenPipeError:  # e.g. `trajopt-nlp predict ... | head`: the reader left, nothing to report
        sys.stderr.close()
        return 0
    except USER_ERRORS as e:
        msg = " ".join(str(e).split()) or type(e).__name__
        print(f"trajopt-nlp {args.command}: error: {msg}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
