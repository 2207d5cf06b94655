"""The ``partaware`` command line. Nothing else in the package parses arguments.

Flags of ``train`` are generated from :class:`partaware.config.TrainConfig`, so a field's help text is
its ``--help`` line and the default shown is the one default in config.py. Every user error prints
one line ``partaware: error: ...`` and exits with status 2 before anything is created or changed.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from . import checks
from .config import BONUS_CHOICES, RESUME_OVERRIDES, TrainConfig, load_json, resolve, validate
from .errors import ConfigError, UsageError, UserError
from .fileio import write_text_atomic
from .rundirs import check_new_run_dir, remove_run_dir


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        # Let "-1e-4" be read as a (bad) value, not as an unknown option, so validation can say why.
        self._negative_number_matcher = re.compile(r"^-\d+$|^-\d*\.?\d+(e[-+]?\d+)?$")

    def error(self, message: str) -> None:  # one line, no usage dump
        raise UsageError(message)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


# -- argparse types: every option of every command is checked while parsing, before any work -------------
def _checked(check: Any, name: str, *args: Any, convert: Any = str, type_name: str = "value") -> Any:
    """An argparse type that converts the text, then runs a :mod:`partaware.checks` function on it."""

    def parse(text: str) -> Any:
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid {type_name} value: {text!r}") from None
        try:
            return check(name, value, *args)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix(_flag(name) + " ")) from None

    parse.__name__ = type_name
    return parse


def _int(name: str, low: int, high: int | None = None) -> Any:
    return _checked(checks.check_int, name, low, high, convert=int, type_name="int")


def _float(name: str, low: float | None = None, high: float | None = None, low_open: bool = False) -> Any:
    return _checked(checks.check_float, name, low, high, low_open, convert=float, type_name="float")


def _seed(name: str = "seed") -> Any:
    return _checked(checks.check_seed, name, convert=int, type_name="int")


def _device(name: str = "device") -> Any:
    return _checked(checks.check_device, name)


def _out_file(name: str, *suffixes: str) -> Any:
    return _checked(checks.check_output_file, name, suffixes)


def _out_dir(name: str) -> Any:
    return _checked(checks.check_output_dir, name)


def _game(text: str) -> str:
    from .games import check_game

    try:
        check_game(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _existing(text: str) -> str:
    if not Path(text).exists():
        raise argparse.ArgumentTypeError(f"{text}: no such run directory or checkpoint file")
    return text


def _add_config_flags(parser: argparse.ArgumentParser) -> None:
    for f in dataclasses.fields(TrainConfig):
        type_name = str(f.type)
        help_text = f.metadata.get("help", "")
        kw: dict[str, Any] = {"default": argparse.SUPPRESS, "dest": f.name}
        if "default" not in help_text:  # a help text that explains its own default keeps it
            help_text += f" (default: {f.default})"
        if type_name == "bool":
            kw["action"] = argparse.BooleanOptionalAction
        else:
            kw["type"] = {"int": int, "float": float}.get(type_name.split(" |")[0], str)
            kw["metavar"] = type_name.split(" |")[0].upper()
            if "choices" in f.metadata:
                kw["choices"] = f.metadata["choices"]
                kw["metavar"] = "{" + ",".join(f.metadata["choices"]) + "}"
        parser.add_argument(_flag(f.name), help=help_text, **kw)


def _add_ray_flags(p: argparse.ArgumentParser, unit: str) -> None:
    """The options of every command that runs its work on the sweep engine (sweep, compare)."""
    p.add_argument(
        "--address",
        default=None,
        help="join this Ray cluster (HOST:PORT as `ray start --head` prints it, or auto; default: "
        "$RAY_ADDRESS, else an embedded local Ray on this machine)",
    )
    p.add_argument(
        "--max-retries",
        type=_int("max_retries", 0, 100),
        default=2,
        help=f"retries of a failed {unit}, each resuming from its last checkpoint (default: 2)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="partaware",
        description="Part-aware exploration bonuses (attention IDM + discrete code + RND) on PPO, for ALE games.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    train = sub.add_parser(
        "train",
        help="train PPO, PPO+RND or the paper's method",
        description="Train an agent. Writes a run directory with config.json, env.json, "
        "versions.json, metrics.jsonl, episodes.jsonl, tb/ (TensorBoard) and checkpoints/.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    train.add_argument(
        "--resume", metavar="RUN_DIR", default=None, help="continue the run in RUN_DIR from its newest good checkpoint"
    )
    train.add_argument(
        "--overwrite", action="store_true", help="delete an existing run directory first instead of refusing"
    )
    train.add_argument(
        "--config",
        metavar="FILE",
        default=None,
        type=_checked(checks.check_input_file, "config"),
        help="start a new run from a saved config.json; the flags given override its values",
    )
    _add_config_flags(train)

    att = sub.add_parser(
        "attention",
        help="draw frames, attention maps and codes of a trained IDM (Fig. 7a-c)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    att.add_argument(
        "path", metavar="RUN_DIR_OR_CHECKPOINT", type=_existing, help="a run directory or a checkpoint file"
    )
    att.add_argument("--out", default="attention.png", type=_out_file("out", ".png"), help="PNG file to write")
    att.add_argument("--frames", type=_int("frames", 1, 64), default=4, help="how many frames to show")
    att.add_argument("--code-n", type=_int("code_n", 1, 49), default=None, help="n of the code z (default: the run's)")
    att.add_argument("--seed", type=_seed(), default=0, help="seed of the environment the agent plays")
    att.add_argument("--device", default="cpu", type=_device(), help="torch device")

    pre = sub.add_parser(
        "pretrain-idm",
        help="pretrain an IDM on a trained agent's transitions for --bonus fixed-feature-rnd (Fig. 2)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    pre.add_argument(
        "path", metavar="RUN_DIR_OR_CHECKPOINT", type=_existing, help="the trained agent whose transitions to gather"
    )
    pre.add_argument(
        "--out", required=True, type=_out_file("out", ".pt"), help="file to write the pretrained IDM to (.pt)"
    )
    pre.add_argument(
        "--transitions",
        type=_int("transitions", 1, 10**7),
        default=40_000,
        help="(o_t, a_t, o_t+1) triples to gather (Table I of the paper uses about 40,000)",
    )
    pre.add_argument(
        "--num-envs", type=_int("num_envs", 1, 4096), default=16, help="parallel environments while gathering"
    )
    pre.add_argument("--idm-input", choices=("rgb160", "gray84"), default=None, help="IDM input (default: the run's)")
    pre.add_argument("--idm-lr", type=_float("idm_lr", 0.0, low_open=True), default=1e-3, help="Adam learning rate")
    pre.add_argument("--epochs", type=_int("epochs", 1, 10_000), default=5, help="passes over the gathered data")
    pre.add_argument("--batch-size", type=_int("batch_size", 1, 65_536), default=256, help="minibatch size")
    pre.add_argument("--seed", type=_seed(), default=0, help="seed of the environments and of training")
    pre.add_argument("--device", default="cpu", type=_device(), help="torch device")
    pre.add_argument("--no-progress", dest="progress", action="store_false", help="hide the progress bar")

    bench = sub.add_parser(
        "bench",
        help="measure where a training step's time goes (env, inference, updates, full loop, memory)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    bench.add_argument("--device", default="cpu", type=_device(), help="cpu, cuda, cuda:1, ...")
    bench.add_argument("--game", default="Seaquest", type=_game, help="game to step")
    bench.add_argument("--num-envs", type=_int("num_envs", 1, 65_536), default=128, help="parallel environments")
    bench.add_argument("--num-steps", type=_int("num_steps", 1, 100_000), default=128, help="rollout length")
    bench.add_argument(
        "--bonus",
        nargs="+",
        default=["rnd", "part-rnd"],
        # not the two that need what a bench env lacks: a pretrained encoder, the agent's true position
        choices=[b for b in BONUS_CHOICES if b not in ("fixed-feature-rnd", "oracle-rnd")],
        help="bonuses to measure (rnd first gives the ratios)",
    )
    bench.add_argument(
        "--idm-input",
        nargs="+",
        default=["gray84", "rgb160"],
        choices=("gray84", "rgb160"),
        help="IDM inputs to measure for the IDM bonuses",
    )
    bench.add_argument(
        "--iterations", type=_int("iterations", 1, 1000), default=1, help="full training iterations timed per bonus"
    )
    bench.add_argument(
        "--init-iters",
        type=_int("init_iters", 0, 1000),
        default=1,
        help="random-agent rollouts timed for the observation-statistics initialisation",
    )
    bench.add_argument(
        "--torch-threads",
        type=_int("torch_threads", 0, checks.MAX_THREADS),
        default=0,
        help="torch threads (0 = the trainer's default)",
    )
    bench.add_argument("--no-channels-last", dest="channels_last", action="store_false", help="NCHW convolutions")
    bench.add_argument(
        "--precision",
        nargs="+",
        default=["fp32"],
        choices=("fp32", "bf16", "auto"),
        help="compute precisions to measure, each bonus in each (full/fp32 gives the ratio); auto resolves to "
        "what `train --precision auto` picks here",
    )
    bench.add_argument(
        "--json", default=None, type=_out_file("json", ".json"), help="also write the report as JSON to this file"
    )
    from .studies import compare as compare_defaults

    p = sub.add_parser(
        "compare",
        help="train several bonuses over several seeds on one budget and compare their exploration",
        description="Run `partaware train` for every (bonus, seed) into OUT/<bonus>-s<seed> (finished runs are "
        "skipped, unfinished ones resumed), then write OUT/summary.json, OUT/summary.md and OUT/compare.png: "
        "distinct position cells visited and first time an episode scored, mean and 95% CI over seeds.",
    )
    p.add_argument(
        "--game",
        default=None,
        type=_game,
        help="game to train on (default: SpriteMaze; with --plot-only: the comparison's)",
    )
    p.add_argument(
        "--bonus",
        nargs="+",
        metavar="B",
        default=None,
        help=f"bonuses to compare, from {', '.join(BONUS_CHOICES)} "
        f"(default: {' '.join(compare_defaults.DEFAULT_BONUSES)}; with --plot-only: those found)",
    )
    p.add_argument(
        "--seeds",
        nargs="+",
        type=_seed("seeds"),
        metavar="S",
        default=None,
        help=f"seeds (default: {' '.join(map(str, compare_defaults.DEFAULT_SEEDS))}; with --plot-only: those found)",
    )
    p.add_argument(
        "--total-steps",
        type=_int("total_steps", 1, 10**13),
        default=None,
        help=f"agent steps per run, summed over envs (default: {compare_defaults.DEFAULT_TOTAL_STEPS:,}: "
        "20-30 minutes for the default SpriteMaze comparison on 2 CPU cores; with --plot-only: the comparison's)",
    )
    p.add_argument(
        "--num-envs",
        type=_int("num_envs", 1, 65_536),
        default=compare_defaults.DEFAULT_NUM_ENVS,
        help=f"parallel environments per run (default: {compare_defaults.DEFAULT_NUM_ENVS})",
    )
    p.add_argument("--jobs", type=_int("jobs", 1, 256), default=1, help="runs trained at the same time (default: 1)")
    _add_ray_flags(p, "run")
    p.add_argument(
        "--out", default=None, type=_out_dir("out"), help="comparison directory (default: runs/compare-<game>)"
    )
    p.add_argument(
        "--train-arg",
        action="append",
        default=[],
        metavar="ARG",
        help="extra `partaware train` flag(s) for every run, repeatable; write the value with '=', "
        "e.g. --train-arg=--idm-input=gray84 or --train-arg='--num-steps 64'",
    )
    p.add_argument(
        "--plot-only",
        action="store_true",
        help="train nothing: re-read the run directories and rewrite the summary and the figure",
    )
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="show the overall progress bar (runs done / total; default: on)",
    )

    _add_sweep_parser(sub)

    nov = sub.add_parser(
        "novelty",
        help="measure whether each bonus sees where the agent is: novelty ROC-AUC "
        "of familiar vs novel agent positions, no RL (see README)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Collect transitions, split them by the agent's position into familiar and "
        "novel, train the IDM and every bonus's predictor on familiar states only, then score "
        "held-out familiar and novel states. Writes novelty.json, novelty.md and novelty.png.",
    )
    nov.add_argument(
        "--quick",
        action="store_true",
        help="the small setting (2 seeds, short training; under 5 minutes on a 2-core CPU) instead of the full one",
    )
    _add_study_flags(nov)
    nov.add_argument(
        "--num-seeds", type=_int("num_seeds", 1, 1000), default=None, help="seeds (default: 2 quick, 3 full)"
    )
    nov.add_argument(
        "--out", default=None, type=_out_dir("out"), help="output directory (default runs/novelty-<source>[-quick])"
    )
    nov.add_argument(
        "--idm-input",
        choices=("gray84", "rgb160"),
        default="gray84",
        help="IDM input (gray84 by default here: 4.6x cheaper on a CPU)",
    )
    nov.add_argument(
        "--idm-steps", type=_int("idm_steps", 1, 10**7), default=None, help="IDM training steps (batch 64)"
    )
    nov.add_argument(
        "--predictor-steps",
        type=_int("predictor_steps", 1, 10**7),
        default=None,
        help="RND predictor steps per variant (batch 64)",
    )
    nov.add_argument(
        "--bonus-lr",
        type=_float("bonus_lr", 0.0, low_open=True),
        default=None,
        help="predictor learning rate (default: the trainer's --bonus-lr)",
    )
    nov.add_argument(
        "--torch-threads",
        type=_int("torch_threads", 0, checks.MAX_THREADS),
        default=0,
        help="torch threads (0 = default)",
    )
    nov.add_argument(
        "--variants",
        nargs="+",
        metavar="V",
        default=None,
        help="rows to run (default: all): rnd, icm, feature-rnd, soft-rnd, 'part-rnd n=1', 'part-rnd n=3', "
        "'part-rnd n=5', 'part-rnd n=20', oracle",
    )
    _add_after_training_parsers(sub)
    _add_report_parser(sub)
    _add_stability_parser(sub)
    return parser


def _sweep_preset(text: str) -> str:
    from .studies.sweep import SWEEP_PRESETS

    if text not in SWEEP_PRESETS:
        raise argparse.ArgumentTypeError(f"unknown preset {text!r}; choose from {', '.join(SWEEP_PRESETS)}")
    return text


def _sweep_set(text: str) -> tuple[str, list[Any]]:
    from .studies.sweep import parse_set

    try:
        return parse_set(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--set ")) from None


def _add_sweep_parser(sub: Any) -> None:
    from .studies.sweep import SWEEP_PRESETS

    p = sub.add_parser(
        "sweep",
        help="train a grid of runs (games x bonuses x seeds x any train flag) on Ray, locally or on a cluster",
        description="Train every trial of a grid as an ordinary `partaware train` run directory OUT/<trial> "
        "(finished trials are skipped, unfinished ones resumed, a failed one retried from its last checkpoint). "
        "Runs on an embedded local Ray unless --address (or RAY_ADDRESS) names a cluster. Needs the sweep extra: "
        'pip install -e ".[sweep]".',
    )
    p.add_argument(
        "--preset",
        type=_sweep_preset,
        default=None,
        help=f"a predefined sweep: {', '.join(SWEEP_PRESETS)} (see README); the flags below change it",
    )
    p.add_argument(
        "--file",
        type=_checked(checks.check_input_file, "file"),
        default=None,
        help="a sweep file (.toml, or .yaml): preset, games, bonuses, seeds, set = {field = value or [values]}, "
        "[[variants]]",
    )
    p.add_argument("--game", nargs="+", type=_game, metavar="G", default=None, help="games (an axis)")
    p.add_argument("--bonus", nargs="+", choices=BONUS_CHOICES, metavar="B", default=None, help="bonuses (an axis)")
    p.add_argument("--seeds", nargs="+", type=_seed("seeds"), metavar="S", default=None, help="seeds (an axis)")
    p.add_argument(
        "--set",
        action="append",
        type=_sweep_set,
        default=[],
        metavar="FIELD=V[,V...]",
        help="any train flag, one value or an axis of several, e.g. --set idm_lr=1e-4,1e-3 (repeatable)",
    )
    p.add_argument("--total-steps", type=_int("total_steps", 1, 10**13), default=None, help="budget of every trial")
    p.add_argument("--out", default=None, type=_out_dir("out"), help="sweep folder (default: runs/sweep-<preset>)")
    _add_ray_flags(p, "trial")
    p.add_argument(
        "--cpus-per-trial",
        type=_float("cpus_per_trial", 0.0, low_open=True),
        default=1.0,
        help="CPUs Ray reserves per trial; also the trial's torch and ALE thread counts unless --set gives them",
    )
    p.add_argument(
        "--gpus-per-trial",
        type=_float("gpus_per_trial", 0.0),
        default=0.0,
        help="GPUs per trial; a fraction (0.25) lets several small trials share one card",
    )
    p.add_argument(
        "--max-concurrent", type=_int("max_concurrent", 1, 100_000), default=None, help="trials running at once"
    )


def _sweep(args: argparse.Namespace) -> int:
    from .studies.sweep import run

    return run(args)


def _compare(args: argparse.Namespace) -> int:
    from .studies.compare import run

    # --train-arg values are parsed by the real `train` parser, so they mean exactly what they mean there.
    try:
        tokens = [tok for value in args.train_arg for tok in shlex.split(value)]
    except ValueError as exc:  # a quote left open
        raise UsageError(f"--train-arg: {exc}") from None
    try:
        parsed = build_parser().parse_args(["train", *tokens])
    except UsageError as exc:
        raise UsageError(f"--train-arg: {exc}") from None
    if parsed.resume is not None or parsed.overwrite:
        raise UsageError("--train-arg: --resume and --overwrite are chosen by compare itself for each run")
    args.train_tokens = tokens
    args.train_given = {
        f.name: getattr(parsed, f.name) for f in dataclasses.fields(TrainConfig) if hasattr(parsed, f.name)
    }
    return run(args)


def _add_study_flags(p: argparse.ArgumentParser) -> None:
    """The flags the off-policy studies (novelty, stability) share, declared once (their handling is
    :func:`_study_setup`)."""
    p.add_argument(
        "--source",
        choices=("maze", "atari"),
        default="maze",
        help="SpriteMaze frames, or ALE frames with the agent's position read from RAM",
    )
    p.add_argument(
        "--game",
        default="Seaquest",
        type=_game,
        help="ALE game for --source atari (positions from RAM: see partaware.envs.ram_positions)",
    )
    p.add_argument("--seed", type=_seed(), default=1, help="first seed; the seeds are S, S+1, ...")
    p.add_argument(
        "--transitions", type=_int("transitions", 100, 10**7), default=None, help="transitions collected per seed"
    )
    p.add_argument(
        "--split-x",
        type=_float("split_x", 0.0, 84.0),
        default=None,
        help="familiar = agent centre x <= this (84x84 pixels; default 42 for the maze, the median x for ALE)",
    )
    p.add_argument("--no-progress", dest="progress", action="store_false", help="hide the progress bar")
    p.add_argument(
        "--precision",
        default="fp32",
        choices=("fp32", "bf16", "auto"),
        help="compute precision of the IDM and the variants' nets, as train --precision",
    )


def _study_setup(
    args: argparse.Namespace, settings: Any, all_variants: Any, fields: tuple[str, ...]
) -> tuple[Any, Any]:
    """What the off-policy studies (novelty, stability) share: the variants picked by name, the settings the
    flags in ``fields`` override, the seeds, a held-out set that fits the transitions, and a game whose
    agent position the RAM holds. Returns (settings, variants)."""
    import dataclasses as dc

    variants = all_variants
    if args.variants:
        known = {v.name: v for v in all_variants}
        unknown = [name for name in args.variants if name not in known]
        if unknown:
            raise UsageError(
                f"--variants: unknown {', '.join(map(repr, unknown))}; choose from {', '.join(map(repr, known))}"
            )
        variants = tuple(known[name] for name in dict.fromkeys(args.variants))
    changes: dict[str, Any] = {name: getattr(args, name) for name in fields if getattr(args, name) is not None}
    num_seeds = args.num_seeds if args.num_seeds is not None else len(settings.seeds)
    checks.check_seed("seed", args.seed, num_seeds)
    changes["seeds"] = tuple(range(args.seed, args.seed + num_seeds))
    settings = dc.replace(settings, **changes)
    if getattr(settings, "evals", 0) > getattr(settings, "steps", float("inf")):
        raise UsageError(f"--evals {settings.evals} is more than the {settings.steps} --steps")
    if settings.transitions < 10 * settings.held_out // 3:
        settings = dc.replace(settings, held_out=max(10, settings.transitions // 10))
    if args.source == "atari":
        from .envs.atari_ram import positions_supported
        from .games import check_game

        check_game(args.game)
        if not positions_supported(args.game):
            raise UsageError(
                f"--game {args.game}: no RAM address of the agent's position is known for it "
                "(see partaware.envs.ram_positions)"
            )
    return settings, variants


def _novelty(args: argparse.Namespace) -> int:
    from .studies.novelty import FULL, QUICK, VARIANTS, run_novelty

    settings, variants = _study_setup(
        args, QUICK if args.quick else FULL, VARIANTS, ("transitions", "idm_steps", "predictor_steps")
    )
    out = Path(
        args.out
        or f"runs/novelty-{args.source}{'-' + args.game if args.source == 'atari' else ''}"
        f"{'-quick' if args.quick else ''}"
    )
    checks.check_output_dir("out", out)
    if args.torch_threads:
        import torch

        torch.set_num_threads(args.torch_threads)
    from .studies.novelty import markdown_table

    try:
        result = run_novelty(
            args.source,
            args.game,
            settings,
            out,
            args.idm_input,
            args.split_x,
            bonus_lr=args.bonus_lr,
            progress=args.progress,
            variants=variants,
            precision=args.precision,
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    print(markdown_table(result))
    print(f"wrote {out / 'novelty.md'}, {out / 'novelty.json'}, {out / 'novelty.png'}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    import json

    from .games import check_game
    from .studies.bench import format_table, run_bench

    check_game(args.game)
    base = TrainConfig(
        game=args.game,
        num_envs=args.num_envs,
        num_steps=args.num_steps,
        device=args.device,
        torch_threads=args.torch_threads,
        channels_last=args.channels_last,
        progress=False,
    )
    validate(resolve(base))
    report = run_bench(
        base, args.bonus, args.idm_input, args.iterations, args.init_iters, tuple(dict.fromkeys(args.precision))
    )
    print(format_table(report))
    if args.json:
        write_text_atomic(args.json, json.dumps(report, indent=2) + "\n", make_parents=True)
    failed = [r["bonus"] for r in report["results"] if "error" in r]
    if failed:
        print(f"partaware: error: the benchmark of {', '.join(failed)} failed (see the table)", file=sys.stderr)
        return 1
    return 0


def _attention(args: argparse.Namespace) -> int:
    from .checkpoint import CheckpointError
    from .studies.figures import attention_figure

    try:
        info = attention_figure(
            Path(args.path), Path(args.out), args.frames, args.code_n, seed=args.seed, device=args.device
        )
    except CheckpointError as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {info['out']}: {info['frames']} frames, n={info['code_n']}, from {info['checkpoint']}")
    return 0


def _pretrain_idm(args: argparse.Namespace) -> int:
    import torch

    from .bonus.attention import AttentionIDM
    from .checkpoint import CheckpointError
    from .studies.pretrain import gather_transitions, load_agent, save_pretrained, train_idm

    out = Path(args.out)
    if out.exists():
        raise UsageError(f"{out} exists; choose another --out")
    device = torch.device(args.device)
    try:
        cfg, state, ckpt = load_agent(Path(args.path), device)
    except CheckpointError as exc:
        raise UsageError(str(exc)) from None
    idm_input = args.idm_input or cfg.idm_input
    torch.manual_seed(args.seed)
    data = gather_transitions(cfg, state["policy"], idm_input, args.transitions, args.num_envs, args.seed, device)
    idm = AttentionIDM(state["identity"]["num_actions"], idm_input).to(device)
    result = train_idm(
        idm, data, args.epochs, args.idm_lr, args.batch_size, device, seed=args.seed, progress=args.progress
    )
    save_pretrained(idm, out, {"game": cfg.game, "source": str(ckpt), **result})
    print(f"wrote {out}: {result['transitions']} transitions, held-out accuracy {result['heldout_accuracy']:.3f}")
    return 0


def _add_after_training_parsers(sub: Any) -> None:
    """eval, idm-accuracy and heatmap: what is done with a trained agent (issue 12)."""
    ev = sub.add_parser(
        "eval",
        help="play a trained agent for N full episodes under its training protocol: scores with a bootstrap CI, video",
        description="Load the newest good checkpoint of a run (or one checkpoint file) and play N full episodes "
        "under the run's own protocol: the same sticky actions, frame skip and episode cap, raw (unclipped) "
        "scores. Each of the parallel envs plays a fixed quota of episodes, so short episodes are not favoured. "
        "Prints the mean, median, min and max of the returns, a bootstrap 95% CI of the mean and the episode "
        "lengths; --json also writes them with the episodes' returns and lengths, the protocol and, where the "
        "env reports positions (SpriteMaze, --env-backend ram), the visit counts.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ev.add_argument("path", metavar="RUN_OR_CHECKPOINT", type=_existing, help="a run directory or a checkpoint file")
    ev.add_argument("--episodes", type=_int("episodes", 1, 100_000), default=10, help="full episodes to play")
    ev.add_argument("--greedy", action="store_true", help="take the policy's most likely action instead of sampling it")
    ev.add_argument(
        "--num-envs", type=_int("num_envs", 1, 1024), default=8, help="envs played side by side (at most --episodes)"
    )
    ev.add_argument(
        "--video",
        default=None,
        type=_out_file("video", ".mp4"),
        metavar="FILE.mp4",
        help="write env 0's first episode as an mp4 (its RGB frames at 480 pixels across)",
    )
    ev.add_argument(
        "--overlay",
        action="store_true",
        help="in the video and the strip, draw the IDM's attention alpha (Eq. 10-11) as a heat map and the code "
        "z cells (Eq. 13) as boxes over each frame (runs with an IDM: part-rnd, soft-rnd, feature-rnd)",
    )
    ev.add_argument(
        "--frames-png",
        default=None,
        type=_out_file("frames_png", ".png"),
        metavar="FILE.png",
        help="write the video's first frames (every 10th step, 8 of them) side by side as one PNG",
    )
    ev.add_argument("--fps", type=_int("fps", 1, 240), default=30, help="frames per second of the video")
    ev.add_argument(
        "--json", default=None, type=_out_file("json", ".json"), metavar="FILE", help="also write the report as JSON"
    )
    ev.add_argument("--seed", type=_seed(), default=0, help="seed of the envs (env i gets S+i) and of the actions")
    ev.add_argument("--device", default="cpu", type=_device(), help="torch device")
    ev.add_argument("--no-progress", dest="progress", action="store_false", help="hide the progress bar")

    acc = sub.add_parser(
        "idm-accuracy",
        help="the accuracy of attention IDMs on a test agent's transitions (Table I's protocol)",
        description="Table I of the paper: a test agent (--agent) plays --episodes full episodes, its "
        "(o_t, a_t, o_t+1) triples within episodes are gathered, --samples of them are drawn with a fixed "
        "seed, and each IDM of --idm (checkpoints of part-rnd, soft-rnd or feature-rnd runs; a run directory "
        "means all of its checkpoints) predicts a_t from (o_t, o_t+1). Prints a table of accuracies against "
        "the chance levels 1/A and the share of the commonest action; --json writes it for `partaware report`.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    acc.add_argument(
        "--agent", required=True, type=_existing, metavar="RUN_OR_CHECKPOINT", help="the test agent that plays"
    )
    acc.add_argument(
        "--idm",
        required=True,
        nargs="+",
        type=_existing,
        metavar="CKPT",
        help="IDM checkpoints, or run directories (all their checkpoints), of the agent's game",
    )
    acc.add_argument("--episodes", type=_int("episodes", 1, 10_000), default=10, help="test agent episodes (paper: 10)")
    acc.add_argument(
        "--samples", type=_int("samples", 1, 10**6), default=2500, help="transitions drawn to test on (paper: 2,500)"
    )
    acc.add_argument(
        "--num-envs", type=_int("num_envs", 1, 1024), default=8, help="envs played side by side (at most --episodes)"
    )
    acc.add_argument("--seed", type=_seed(), default=0, help="seed of the episodes and of the sample")
    acc.add_argument(
        "--json", default=None, type=_out_file("json", ".json"), metavar="FILE", help="also write the report as JSON"
    )
    acc.add_argument("--device", default="cpu", type=_device(), help="torch device")
    acc.add_argument("--no-progress", dest="progress", action="store_false", help="hide the progress bars")

    hm = sub.add_parser(
        "heatmap",
        help="where the agents go: visit-count heat maps side by side (Fig. 14) and trajectories (Fig. 13a)",
        description="For each RUN, draw how often its agent was in each place as a log-scaled heat map over a "
        "frame of the game (Fig. 14), runs side by side; --trajectories K adds a row with the paths of K played "
        "episodes in one room (Fig. 13a). Positions exist only for SpriteMaze and for ALE runs trained with "
        "--env-backend ram (Seaquest, Qbert, Zaxxon, Hero, MontezumaRevenge).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    hm.add_argument(
        "runs",
        nargs="+",
        metavar="RUN",
        type=_existing,
        help="run directories; with --source eval also checkpoint files or JSON files of `partaware eval --json`",
    )
    hm.add_argument(
        "--source",
        choices=("train", "eval"),
        default="train",
        help="train: the counts the trainer kept over the whole run (visits.json); eval: play --episodes "
        "episodes of the trained agent and count those (or read an eval JSON)",
    )
    hm.add_argument(
        "--out", default="heatmap.png", type=_out_file("out", ".png"), metavar="FILE.png", help="PNG file to write"
    )
    hm.add_argument(
        "--room",
        type=_int("room", 0, 255),
        default=None,
        help="room to draw in games with rooms (MontezumaRevenge; Hero: the screen); default: the start room",
    )
    hm.add_argument(
        "--episodes", type=_int("episodes", 1, 10_000), default=5, help="episodes played per run with --source eval"
    )
    hm.add_argument(
        "--trajectories",
        type=_int("trajectories", 0, 100),
        default=0,
        help="also play this many episodes per run and draw their paths in the room (Fig. 13a)",
    )
    hm.add_argument("--greedy", action="store_true", help="played episodes take the most likely action")
    hm.add_argument("--seed", type=_seed(), default=0, help="seed of the played episodes and of the background frame")
    hm.add_argument("--device", default="cpu", type=_device(), help="torch device")
    hm.add_argument("--no-progress", dest="progress", action="store_false", help="hide the progress bars")


def _cmd_eval(args: argparse.Namespace) -> int:
    from .studies.evaluate import evaluate, format_report

    if args.overlay and args.video is None and args.frames_png is None:
        raise UsageError("--overlay draws over the video: pass --video FILE.mp4 or --frames-png FILE.png too")
    result = evaluate(
        Path(args.path),
        args.episodes,
        greedy=args.greedy,
        seed=args.seed,
        device=args.device,
        num_envs=args.num_envs,
        video=None if args.video is None else Path(args.video),
        overlay=args.overlay,
        frames_png=None if args.frames_png is None else Path(args.frames_png),
        fps=args.fps,
        json_out=None if args.json is None else Path(args.json),
        progress=args.progress,
    )
    print(format_report(result))
    if args.json:
        print(f"wrote {args.json}")
    return 0


def _cmd_idm_accuracy(args: argparse.Namespace) -> int:
    from .studies.idm_accuracy import format_table, run_idm_accuracy, write_json

    report = run_idm_accuracy(
        Path(args.agent),
        [Path(p) for p in args.idm],
        episodes=args.episodes,
        samples=args.samples,
        seed=args.seed,
        device=args.device,
        num_envs=args.num_envs,
        progress=args.progress,
    )
    print(format_table(report))
    if args.json:
        write_json(report, Path(args.json))
        print(f"wrote {args.json}")
    return 0


def _cmd_heatmap(args: argparse.Namespace) -> int:
    from .studies.heatmap import heatmap_figure

    info = heatmap_figure(
        [Path(r) for r in args.runs],
        Path(args.out),
        source=args.source,
        room=args.room,
        episodes=args.episodes,
        trajectories=args.trajectories,
        greedy=args.greedy,
        seed=args.seed,
        device=args.device,
        progress=args.progress,
    )
    shown = "; ".join(f"{p['label']}: {p['visits']:,} visits" for p in info["panels"])
    print(f"wrote {info['out']}: {shown}")
    return 0


def _add_report_parser(sub: Any) -> None:
    """report: many run directories -> the paper's Fig. 12, Table II, rliable aggregates, IDM accuracy (issue 12)."""
    rep = sub.add_parser(
        "report",
        help="read many run directories and write the paper's Fig. 12, Table II, rliable aggregates and IDM "
        "accuracy as one offline HTML page",
        description="Find every run directory under RUNS_ROOT (at any depth: a sweep folder, a folder of runs), "
        "group the runs by game, method and seed, and write into --out: index.html (one static page, no network), "
        "report.json (every number), table2.md, and PNG figures: learning curves as Fig. 12 (mean over seeds, "
        "min-max band), final scores as Table II beside the paper's six rows, human-normalised IQM, optimality "
        "gap, performance profiles and P(part-rnd > rnd) with rliable, and the IDM's accuracy over training. "
        "Runs whose protocol differs (num_envs, num_steps, frame skip, sticky actions, episode cap; the budget "
        "within a game) or whose settings differ within one game and bonus are refused unless --allow-mixed.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    rep.add_argument("runs_root", metavar="RUNS_ROOT", help="folder holding the run directories (searched recursively)")
    rep.add_argument(
        "--out",
        default=None,
        type=_out_dir("out"),
        help="output folder (default: RUNS_ROOT/report; beside RUNS_ROOT when it is itself one run directory)",
    )
    rep.add_argument(
        "--allow-mixed",
        action="store_true",
        help="report runs of different protocols or settings anyway: runs of one game and bonus that differ become "
        "separate methods labelled by what differs, and the page lists the differences",
    )
    rep.add_argument(
        "--reps",
        type=_int("reps", 100, 1_000_000),
        default=2000,
        help="bootstrap replications of rliable's confidence intervals",
    )
    rep.add_argument("--seed", type=_seed(), default=0, help="seed of the bootstrap (the intervals are reproducible)")
    rep.add_argument("--no-progress", dest="progress", action="store_false", help="hide the progress lines")


def _cmd_report(args: argparse.Namespace) -> int:
    from .studies import report, report_html

    data = report.build(
        Path(args.runs_root),
        out=None if args.out is None else Path(args.out),
        allow_mixed=args.allow_mixed,
        reps=args.reps,
        seed=args.seed,
        progress=sys.stderr if args.progress else None,
        warn=sys.stderr,
        command=shlex.join(["partaware", "report", *sys.argv[2:]]) if sys.argv[1:2] == ["report"] else None,
    )
    page = report_html.write_page(data["out"], data)
    print(report.table2_markdown(data))
    print(
        f"wrote {page} (open it in a browser), {Path(data['out']) / report.REPORT_JSON}, "
        f"{Path(data['out']) / report.TABLE2_MD} and {sum(1 for f in data['figures'].values() if f)} figures"
    )
    return 0


def _train(args: argparse.Namespace) -> int:
    # The order (issue 16): check everything, then delete (--overwrite), then work.
    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig) if hasattr(args, f.name)}
    if args.resume is not None and args.config is not None:
        raise UsageError("--resume continues a run with its own config.json; --config starts a new one: pass one")
    if args.resume is not None:
        run_dir = Path(args.resume)
        if not run_dir.is_dir():
            raise UsageError(f"--resume {run_dir}: no such run directory")
        if not (run_dir / "config.json").is_file():
            raise UsageError(f"--resume {run_dir}: no config.json there; is it a partaware run directory?")
        not_allowed = sorted(set(given) - set(RESUME_OVERRIDES) - {"run_dir"})
        if not_allowed:
            raise UsageError(
                f"--resume continues a run as it was configured; these flags would change it: "
                f"{', '.join(_flag(n) for n in not_allowed)} (allowed: "
                f"{', '.join(_flag(n) for n in RESUME_OVERRIDES)})"
            )
        saved = load_json(run_dir / "config.json")
        cfg = dataclasses.replace(
            saved, run_dir=str(run_dir), **{k: v for k, v in given.items() if k in RESUME_OVERRIDES}
        )
        try:
            validate(cfg)
        except ConfigError as exc:
            raise UsageError(f"--resume {run_dir}: config.json: {exc}") from None
    elif args.config is not None:  # a saved config.json, with the flags given on top (issue 13)
        try:
            saved = load_json(args.config)
        except ConfigError as exc:
            raise UsageError(f"--config {exc}") from None
        cfg = resolve(dataclasses.replace(saved, **given))
        validate(cfg)
    else:
        cfg = resolve(TrainConfig(**given))
        validate(cfg)
    from .games import check_game

    check_game(cfg.game)
    if cfg.env_backend == "ram" and cfg.game != "SpriteMaze":
        from .envs.atari_ram import positions_supported

        if not positions_supported(cfg.game):
            raise UsageError(
                f"--env-backend ram: no RAM address of the agent's position is known for "
                f"{cfg.game} (see partaware.envs.ram_positions); use --env-backend vector"
            )
    run_dir = Path(cfg.run_dir)
    if args.resume is None:
        if cfg.fixed_encoder is not None:  # a fresh run reads it; a resumed one has it in its checkpoint
            from .bonus.pretrained import check_pretrained_file

            check_pretrained_file(cfg.fixed_encoder, cfg.game, cfg.idm_input)
        check_new_run_dir(run_dir, args.overwrite)
        if args.overwrite:
            remove_run_dir(run_dir)

    from .agents.ppo.trainer import Trainer
    from .errors import NonFiniteError

    trainer = Trainer(cfg, resume=args.resume is not None)
    try:
        row = trainer.train()
    except NonFiniteError as exc:
        print(
            f"partaware: error: {exc}; the step was not applied, the state at the failure is in "
            f"{run_dir}/checkpoints/debug-*.pt and --resume continues from the last good checkpoint",
            file=sys.stderr,
        )
        return 1
    except OSError as exc:  # a full disk, a vanished directory: the last good checkpoint survives
        from .checkpoint import checkpoint_paths

        good = checkpoint_paths(run_dir)
        print(
            f"partaware: error: writing the run failed: {exc.strerror or exc}; "
            f"{'last good checkpoint ' + str(good[-1]) if good else 'no checkpoint was written'}",
            file=sys.stderr,
        )
        return 1
    if trainer.stopped_by is not None:
        where = (
            f"at step {trainer.global_step:,}"
            if trainer.iteration
            else "during the random-agent phase, before the first update (a resume starts it afresh)"
        )
        print(
            f"partaware: stopped by signal {trainer.stopped_by} {where}; resume with: "
            f"partaware train --resume {run_dir}",
            file=sys.stderr,
        )
        return 128 + trainer.stopped_by
    ret = row.get("return_mean_100")
    print(
        f"done: {trainer.global_step} steps, {trainer.iteration} updates, mean return of last 100 episodes "
        f"{'n/a' if ret is None else f'{ret:.1f}'}; run directory {run_dir}"
    )
    return 0


def _add_stability_parser(sub: Any) -> None:
    """stability: the drifting-IDM experiment of issue 14 (is z stable where alpha and f drift?)."""
    st = sub.add_parser(
        "stability",
        help="measure how much each bonus's input and bonus drift while the IDM keeps learning on a widening "
        "stream, and its novelty AUC over time, no RL (see README)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Collect transitions, hold out familiar and novel probe states, then train one IDM and every "
        "variant's predictor together (per minibatch one IDM step, then one predictor step with the extra input "
        "from the IDM as it is now) on a stream that widens from the familiar region to the whole space. At "
        "every evaluation: the drift of z, alpha and f, the change and rank correlation of each variant's bonus, "
        "and the novelty AUC. Writes stability.json, stability.md and stability.png.",
    )
    st.add_argument(
        "--quick",
        action="store_true",
        help="the small setting (3 seeds, short training; under 5 minutes on a 2-core CPU) instead of the full one",
    )
    _add_study_flags(st)
    st.add_argument("--num-seeds", type=_int("num_seeds", 1, 1000), default=None, help="seeds (default: 3)")
    st.add_argument(
        "--out", default=None, type=_out_dir("out"), help="output directory (default runs/stability-<source>[-quick])"
    )
    st.add_argument(
        "--idm-input",
        choices=("gray84", "rgb160"),
        default="gray84",
        help="IDM input (gray84 by default here: 4.6x cheaper on a CPU; rgb160 is the paper's)",
    )
    st.add_argument(
        "--steps",
        type=_int("steps", 2, 10**7),
        default=None,
        help="minibatches: one IDM step, then one step of every predictor (default: 120 quick, 2000 full)",
    )
    st.add_argument(
        "--evals", type=_int("evals", 2, 1000), default=None, help="evaluations after the start (default: 5 / 10)"
    )
    st.add_argument(
        "--idm-pretrain-steps",
        type=_int("idm_pretrain_steps", 0, 10**7),
        default=None,
        help="IDM steps on the familiar region before the run (0: untrained at the start; default 400 quick, 600 full)",
    )
    st.add_argument(
        "--frozen-idm",
        action="store_true",
        help="control: the IDM does not learn during the run (as in `novelty`); its drift is then exactly 0",
    )
    st.add_argument(
        "--bonus-lr",
        type=_float("bonus_lr", 0.0, low_open=True),
        default=None,
        help="predictor learning rate (default: the trainer's --bonus-lr; the IDM's is the trainer's --idm-lr)",
    )
    st.add_argument(
        "--torch-threads",
        type=_int("torch_threads", 0, checks.MAX_THREADS),
        default=1,
        help="torch threads (0 = torch's default; 1 by default: the nets and batches are small, and on a shared "
        "2-core machine two threads made a predictor step 20x slower)",
    )
    st.add_argument(
        "--variants",
        nargs="+",
        metavar="V",
        default=None,
        help="rows to run (default: all): rnd, 'part-rnd n=1', 'part-rnd n=3', 'part-rnd n=5', soft-rnd, "
        "feature-rnd, oracle",
    )


def _cmd_stability(args: argparse.Namespace) -> int:
    from .studies.stability import FULL, QUICK, VARIANTS, markdown_table, run_stability

    settings, variants = _study_setup(
        args, QUICK if args.quick else FULL, VARIANTS, ("transitions", "steps", "evals", "idm_pretrain_steps")
    )
    out = Path(
        args.out
        or f"runs/stability-{args.source}{'-' + args.game if args.source == 'atari' else ''}"
        f"{'-' + args.idm_input if args.idm_input != 'gray84' else ''}{'-quick' if args.quick else ''}"
    )
    checks.check_output_dir("out", out)
    if args.torch_threads:
        import torch

        torch.set_num_threads(args.torch_threads)
    try:
        result = run_stability(
            args.source,
            args.game,
            settings,
            out,
            args.idm_input,
            args.split_x,
            variants=variants,
            bonus_lr=args.bonus_lr,
            progress=args.progress,
            precision=args.precision,
            freeze_idm=args.frozen_idm,
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    print(markdown_table(result))
    print(f"wrote {out / 'stability.md'}, {out / 'stability.json'}, {out / 'stability.png'}")
    return 0


COMMANDS = {
    "train": _train,
    "attention": _attention,
    "pretrain-idm": _pretrain_idm,
    "bench": _bench,
    "novelty": _novelty,
    "compare": _compare,
    "sweep": _sweep,
    "eval": _cmd_eval,
    "idm-accuracy": _cmd_idm_accuracy,
    "heatmap": _cmd_heatmap,
    "report": _cmd_report,
    "stability": _cmd_stability,
}


def dispatch(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the command; a :class:`UserError` propagates (tests use this)."""
    args = build_parser().parse_args(argv)
    return COMMANDS[args.command](args)


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return dispatch(argv)
    except UserError as exc:
        print(f"partaware: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("partaware: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
