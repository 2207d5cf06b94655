"""The ``partaware`` command line. Nothing else in the package parses arguments.

Flags of ``train`` are generated from :class:`partaware.config.TrainConfig`, so a field's help text is
its ``--help`` line and the default shown is the one default in config.py. Every user error prints
one line ``partaware: error: ...`` and exits with status 2 before anything is created or changed.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import shlex
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .config import BONUS_CHOICES, RESUME_OVERRIDES, TrainConfig, load_json, resolve, validate
from .errors import ConfigError, UsageError, UserError


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        # Let "-1e-4" be read as a (bad) value, not as an unknown option, so validation can say why.
        self._negative_number_matcher = re.compile(r"^-\d+$|^-\d*\.?\d+(e[-+]?\d+)?$")

    def error(self, message: str) -> None:  # one line, no usage dump
        raise UsageError(message)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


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
    _add_config_flags(train)

    att = sub.add_parser(
        "attention",
        help="draw frames, attention maps and codes of a trained IDM (Fig. 7a-c)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    att.add_argument("path", metavar="RUN_DIR_OR_CHECKPOINT", help="a run directory or a checkpoint file")
    att.add_argument("--out", default="attention.png", help="PNG file to write")
    att.add_argument("--frames", type=int, default=4, help="how many frames to show")
    att.add_argument("--code-n", type=int, default=None, help="n of the code z (default: the run's)")
    att.add_argument("--seed", type=int, default=0, help="seed of the environment the agent plays")
    att.add_argument("--device", default="cpu", help="torch device")

    pre = sub.add_parser(
        "pretrain-idm",
        help="pretrain an IDM on a trained agent's transitions for --bonus fixed-feature-rnd (Fig. 2)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    pre.add_argument("path", metavar="RUN_DIR_OR_CHECKPOINT", help="the trained agent whose transitions to gather")
    pre.add_argument("--out", required=True, help="file to write the pretrained IDM to (.pt)")
    pre.add_argument(
        "--transitions",
        type=int,
        default=40_000,
        help="(o_t, a_t, o_t+1) triples to gather (Table I of the paper uses about 40,000)",
    )
    pre.add_argument("--num-envs", type=int, default=16, help="parallel environments while gathering")
    pre.add_argument("--idm-input", choices=("rgb160", "gray84"), default=None, help="IDM input (default: the run's)")
    pre.add_argument("--idm-lr", type=float, default=1e-3, help="Adam learning rate")
    pre.add_argument("--epochs", type=int, default=5, help="passes over the gathered data")
    pre.add_argument("--batch-size", type=int, default=256, help="minibatch size")
    pre.add_argument("--seed", type=int, default=0, help="seed of the environments and of training")
    pre.add_argument("--device", default="cpu", help="torch device")
    pre.add_argument("--no-progress", dest="progress", action="store_false", help="hide the progress bar")

    bench = sub.add_parser(
        "bench",
        help="measure where a training step's time goes (env, inference, updates, full loop, memory)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    bench.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1, ...")
    bench.add_argument("--game", default="Seaquest", help="game to step")
    bench.add_argument("--num-envs", type=int, default=128, help="parallel environments")
    bench.add_argument("--num-steps", type=int, default=128, help="rollout length")
    bench.add_argument(
        "--bonus",
        nargs="+",
        default=["rnd", "part-rnd"],
        choices=BONUS_CHOICES[:-1],
        help="bonuses to measure (rnd first gives the ratios)",
    )
    bench.add_argument(
        "--idm-input",
        nargs="+",
        default=["gray84", "rgb160"],
        choices=("gray84", "rgb160"),
        help="IDM inputs to measure for the IDM bonuses",
    )
    bench.add_argument("--iterations", type=int, default=1, help="full training iterations timed per bonus")
    bench.add_argument(
        "--init-iters",
        type=int,
        default=1,
        help="random-agent rollouts timed for the observation-statistics initialisation",
    )
    bench.add_argument("--torch-threads", type=int, default=0, help="torch threads (0 = the trainer's default)")
    bench.add_argument("--no-channels-last", dest="channels_last", action="store_false", help="NCHW convolutions")
    bench.add_argument("--json", default=None, help="also write the report as JSON to this file")
    from .studies import compare as compare_defaults

    p = sub.add_parser(
        "compare",
        help="train several bonuses over several seeds on one budget and compare their exploration",
        description="Run `partaware train` for every (bonus, seed) into OUT/<bonus>-s<seed> (finished runs are "
        "skipped, unfinished ones resumed), then write OUT/summary.json, OUT/summary.md and OUT/compare.png: "
        "distinct position cells visited and first time an episode scored, mean and 95% CI over seeds.",
    )
    p.add_argument(
        "--game", default=None, help="game to train on (default: SpriteMaze; with --plot-only: the comparison's)"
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
        type=int,
        metavar="S",
        default=None,
        help=f"seeds (default: {' '.join(map(str, compare_defaults.DEFAULT_SEEDS))}; with --plot-only: those found)",
    )
    p.add_argument(
        "--total-steps",
        type=int,
        default=None,
        help=f"agent steps per run, summed over envs (default: {compare_defaults.DEFAULT_TOTAL_STEPS:,}: "
        "20-30 minutes for the default SpriteMaze comparison on 2 CPU cores; with --plot-only: the comparison's)",
    )
    p.add_argument(
        "--num-envs",
        type=int,
        default=compare_defaults.DEFAULT_NUM_ENVS,
        help=f"parallel environments per run (default: {compare_defaults.DEFAULT_NUM_ENVS})",
    )
    p.add_argument("--jobs", type=int, default=1, help="runs trained at the same time (default: 1)")
    p.add_argument("--out", default=None, help="comparison directory (default: runs/compare-<game>)")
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
    nov.add_argument(
        "--source",
        choices=("maze", "atari"),
        default="maze",
        help="SpriteMaze frames, or ALE frames with the agent's position read from RAM",
    )
    nov.add_argument(
        "--game",
        default="Seaquest",
        help="ALE game for --source atari (positions from RAM: see partaware.envs.ram_positions)",
    )
    nov.add_argument("--seed", type=int, default=1, help="first seed; the seeds are S, S+1, ...")
    nov.add_argument("--num-seeds", type=int, default=None, help="seeds (default: 2 quick, 3 full)")
    nov.add_argument("--out", default=None, help="output directory (default runs/novelty-<source>[-quick])")
    nov.add_argument(
        "--idm-input",
        choices=("gray84", "rgb160"),
        default="gray84",
        help="IDM input (gray84 by default here: 4.6x cheaper on a CPU)",
    )
    nov.add_argument("--transitions", type=int, default=None, help="transitions collected per seed")
    nov.add_argument("--idm-steps", type=int, default=None, help="IDM training steps (batch 64)")
    nov.add_argument("--predictor-steps", type=int, default=None, help="RND predictor steps per variant (batch 64)")
    nov.add_argument(
        "--split-x",
        type=float,
        default=None,
        help="familiar = agent centre x <= this (84x84 pixels; default 42 for the maze, the median x for ALE)",
    )
    nov.add_argument(
        "--bonus-lr", type=float, default=None, help="predictor learning rate (default: the trainer's --bonus-lr)"
    )
    nov.add_argument("--torch-threads", type=int, default=0, help="torch threads (0 = torch's default)")
    nov.add_argument("--no-progress", dest="progress", action="store_false", help="hide the progress bar")
    return parser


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


def _novelty(args: argparse.Namespace) -> int:
    import dataclasses as dc

    from .studies.novelty import FULL, QUICK, run_novelty

    settings = QUICK if args.quick else FULL
    changes: dict[str, Any] = {}
    for name in ("transitions", "idm_steps", "predictor_steps"):
        value = getattr(args, name)
        if value is not None:
            if value < 1:
                raise UsageError(f"--{name.replace('_', '-')} must be >= 1")
            changes[name] = value
    num_seeds = args.num_seeds if args.num_seeds is not None else len(settings.seeds)
    if num_seeds < 1:
        raise UsageError("--num-seeds must be >= 1")
    changes["seeds"] = tuple(range(args.seed, args.seed + num_seeds))
    settings = dc.replace(settings, **changes)
    if settings.transitions < 10 * settings.held_out // 3:
        settings = dc.replace(settings, held_out=max(10, settings.transitions // 10))
    if args.bonus_lr is not None and not args.bonus_lr > 0:
        raise UsageError("--bonus-lr must be > 0")
    if args.source == "atari":
        from .envs.atari_ram import positions_supported
        from .games import check_game

        check_game(args.game)
        if not positions_supported(args.game):
            raise UsageError(
                f"--game {args.game}: no RAM address of the agent's position is known for it "
                "(see partaware.envs.ram_positions)"
            )
    out = Path(
        args.out
        or f"runs/novelty-{args.source}{'-' + args.game if args.source == 'atari' else ''}"
        f"{'-quick' if args.quick else ''}"
    )
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a directory")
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

    for name in ("num_envs", "num_steps", "iterations"):
        if getattr(args, name) < 1:
            raise UsageError(f"--{name.replace('_', '-')} must be >= 1")
    if args.init_iters < 0:
        raise UsageError("--init-iters must be >= 0")
    check_game(args.game)
    if args.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise UsageError("--device cuda: no CUDA device is visible to torch")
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
    report = run_bench(base, args.bonus, args.idm_input, args.iterations, args.init_iters)
    print(format_table(report))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    failed = [r["bonus"] for r in report["results"] if "error" in r]
    if failed:
        print(f"partaware: error: the benchmark of {', '.join(failed)} failed (see the table)", file=sys.stderr)
        return 1
    return 0


def _attention(args: argparse.Namespace) -> int:
    from .checkpoint import CheckpointError
    from .studies.figures import attention_figure

    if args.frames < 1:
        raise UsageError("--frames must be >= 1")
    if args.code_n is not None and not 1 <= args.code_n <= 49:
        raise UsageError(f"--code-n must be between 1 and the 49 cells of the attention map, got {args.code_n}")
    if not args.out.endswith(".png"):
        raise UsageError(f"--out {args.out}: write a .png file")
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

    for name in ("transitions", "num_envs", "epochs", "batch_size"):
        if getattr(args, name) < 1:
            raise UsageError(f"--{name.replace('_', '-')} must be >= 1")
    if not args.idm_lr > 0:
        raise UsageError("--idm-lr must be > 0")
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


def _train(args: argparse.Namespace) -> int:
    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig) if hasattr(args, f.name)}
    if args.resume is not None:
        run_dir = Path(args.resume)
        if not (run_dir / "config.json").is_file():
            raise UsageError(f"--resume {run_dir}: no config.json there; is it a partaware run directory?")
        not_allowed = sorted(set(given) - set(RESUME_OVERRIDES) - {"run_dir"})
        if not_allowed:
            raise UsageError(
                f"--resume continues a run as it was configured; these flags would change it: "
                f"{', '.join(_flag(n) for n in not_allowed)} (allowed: "
                f"{', '.join(_flag(n) for n in RESUME_OVERRIDES)})"
            )
        try:
            cfg = dataclasses.replace(
                load_json(run_dir / "config.json"),
                run_dir=str(run_dir),
                **{k: v for k, v in given.items() if k in RESUME_OVERRIDES},
            )
        except (ConfigError, ValueError, TypeError) as exc:
            raise UsageError(f"--resume {run_dir}: config.json is unreadable: {exc}") from None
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
        _check_run_dir(run_dir, args.overwrite)
        if args.overwrite and run_dir.exists():
            shutil.rmtree(run_dir)

    from .errors import CheckpointError, NonFiniteError
    from .train import Trainer

    try:
        trainer = Trainer(cfg, resume=args.resume is not None)
    except CheckpointError as exc:
        raise UsageError(str(exc)) from None
    try:
        row = trainer.train()
    except NonFiniteError as exc:
        print(f"partaware: error: {exc}; a debug checkpoint was saved in {run_dir}", file=sys.stderr)
        return 1
    ret = row.get("return_mean_100")
    print(
        f"done: {trainer.global_step} steps, {trainer.iteration} updates, mean return of last 100 episodes "
        f"{'n/a' if ret is None else f'{ret:.1f}'}; run directory {run_dir}"
    )
    return 0


def _check_run_dir(run_dir: Path, overwrite: bool) -> None:
    if run_dir.exists() and not run_dir.is_dir():
        raise UsageError(f"run directory {run_dir} exists and is not a directory")
    if run_dir.exists() and any(run_dir.iterdir()) and not overwrite:
        raise UsageError(
            f"run directory {run_dir} already exists; pass --resume {run_dir} to continue it "
            "or --overwrite to replace it"
        )
    parent = run_dir
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"run directory {run_dir} cannot be created: {parent} is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"run directory {run_dir} cannot be created: {parent} is not writable")


COMMANDS = {
    "train": _train,
    "attention": _attention,
    "pretrain-idm": _pretrain_idm,
    "bench": _bench,
    "novelty": _novelty,
    "compare": _compare,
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
