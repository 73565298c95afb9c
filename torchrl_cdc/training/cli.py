"""Command-line front end shared by ``examples/train_cdc.py`` and the baselines.

Every field of :class:`TrainConfig` and of the algorithm's config dataclass (including its
nested ``schedule``) becomes a ``--flag`` with the config's default: the paper's value, except
where the README's "Training" section lists a departure (e.g. ``--strength-hidden-sizes``).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import shlex
import sys
import typing
from pathlib import Path
from typing import Any

from torchrl_cdc.algorithms import ALGORITHMS, NonFiniteLossError
from torchrl_cdc.training.config import RESUME_OVERRIDES, TrainConfig
from torchrl_cdc.training.run_loader import load_run_configs
from torchrl_cdc.training.run_lock import RunClaimed
from torchrl_cdc.training.trainer import Trainer

PRESETS: dict[str, dict[str, Any]] = {
    # Enough frames to see CDC's Formation reward leave its plateau.
    "demo": {
        "frames": 300_000,
        "eval_every": 50_000,
        "eval_episodes": 50,
        "final_eval_episodes": 100,
    },
    # Seconds: a smoke test of every output.
    "tiny": {
        "frames": 3_000,
        "num_envs": 10,
        "eval_every": 1_500,
        "eval_episodes": 4,
        "final_eval_episodes": 4,
        "warmup_frames": 500,
        "batch_size": 64,
        "frames_per_update": 100,
        "progress_bar": False,
    },
}
# Set by their own flags: --scenario-kwarg KEY=VALUE, and --actions {continuous,discrete}
# (a --[no-]continuous-actions beside it could contradict it).
_SKIPPED = {"scenario_kwargs", "continuous_actions"}


def output_file(suffix: str):
    """An argparse type for a file to write, refused up front rather than after the work:
    it must end in ``suffix`` and not be a folder, and its first existing parent must be one."""

    def parse(text: str) -> Path:
        path = Path(text)
        if path.suffix.lower() != suffix:
            raise argparse.ArgumentTypeError(f"must name a {suffix} file, got {text}")
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"{text} is a folder")
        parent = next(p for p in path.absolute().parents if p.exists())
        if not parent.is_dir():
            raise argparse.ArgumentTypeError(f"{parent} is a file, not a folder")
        return path

    return parse


def positive_int(text: str) -> int:
    """An argparse type for a count, refused below 1 before any work starts."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def run_directory(text: str) -> Path:
    """An argparse type for a saved run: its ``config.json`` must load, so that a mistyped
    folder late in a list is refused before the work on the others, not after."""
    path = Path(text)
    try:
        load_run_configs(path)
    except (ValueError, FileNotFoundError) as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return path


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _field_type(cls: type, field: dataclasses.Field) -> Any:
    return typing.get_type_hints(cls)[field.name]


def _add_dataclass_flags(
    parser: argparse.ArgumentParser, cls: type, group_title: str, defaults: Any | None = None
) -> None:
    """One flag per field of ``cls``; ``defaults`` (an instance) gives the values ``--help``
    shows, so a nested config shows its parent's default (CDC's schedule, not the class's)."""
    group = parser.add_argument_group(group_title)
    for field in dataclasses.fields(cls):
        if field.name in _SKIPPED or parser_has(parser, field.name):
            continue
        hint = _field_type(cls, field)
        if defaults is not None:
            default = getattr(defaults, field.name)
        elif field.default is not dataclasses.MISSING:
            default = field.default
        else:
            default = field.default_factory()
        if dataclasses.is_dataclass(hint):
            _add_dataclass_flags(parser, hint, f"{group_title}: {field.name}", default)
            continue
        kwargs: dict[str, Any] = {
            "dest": field.name,
            "default": None,
            "help": f"default: {default}",
        }
        if hint is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif typing.get_origin(hint) is tuple:
            kwargs["type"] = _int_tuple
        elif hint in (int, float, str):
            kwargs["type"] = hint
        else:  # Optional[int]
            kwargs["type"] = int
        group.add_argument(_flag(field.name), **kwargs)


def parser_has(parser: argparse.ArgumentParser, dest: str) -> bool:
    return any(action.dest == dest for action in parser._actions)


def _int_tuple(text: str) -> tuple[int, ...]:
    if text.strip().lower() == "none":
        return ()  # no hidden layer, e.g. --strength-hidden-sizes none
    try:
        values = tuple(int(part) for part in text.split(",") if part)
    except ValueError as error:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from error
    if not values or any(v <= 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive sizes, got {text!r}")
    return values


def _scenario_kwarg(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    # JSON first (``false``, ``[1, 2]``), then Python literals (``False``, ``None``), since users
    # write both; anything else stays a string for the scenario's own validation to judge.
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        pass
    try:
        return key, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return key, value


def build_parser(algorithms: list[str], description: str) -> argparse.ArgumentParser:
    # No abbreviated flags: a run's saved command and the grid scripts' checks of the flags
    # they pass on (compare.py and sweep.py refuse those they set themselves) read full names.
    parser = argparse.ArgumentParser(description=description, allow_abbrev=False)
    if len(algorithms) > 1:
        # Required for a new run; a resumed run reads its algorithm from DIR/config.json.
        parser.add_argument("--algorithm", choices=algorithms)
    parser.add_argument(
        "--out", type=Path, help="run directory (default: runs/<algo>_<task>_N<n>_s<seed>)"
    )
    parser.add_argument("--resume", type=Path, metavar="DIR", help="continue the run in DIR")
    parser.add_argument(
        "--preset", choices=sorted(PRESETS), help="a named budget (flags override it)"
    )
    parser.add_argument(
        "--actions",
        choices=("continuous", "discrete"),
        default=None,
        help="action mode (default: continuous)",
    )
    parser.add_argument(
        "--scenario-kwarg", type=_scenario_kwarg, action="append", default=[], metavar="KEY=VALUE"
    )
    _add_dataclass_flags(parser, TrainConfig, "run")
    for name in algorithms:
        _add_dataclass_flags(parser, ALGORITHMS[name].config_cls, f"{name} hyperparameters")
    return parser


def _field_names(*classes: type) -> set[str]:
    """The flag names of these configs, nested ones included."""
    names = set()
    for cls in classes:
        for field in dataclasses.fields(cls):
            hint = _field_type(cls, field)
            names |= _field_names(hint) if dataclasses.is_dataclass(hint) else {field.name}
    return names


def _apply(cls: type, values: dict[str, Any], base: Any | None = None) -> Any:
    kwargs = {}
    for field in dataclasses.fields(cls):
        hint = _field_type(cls, field)
        current = getattr(base, field.name) if base is not None else None
        if dataclasses.is_dataclass(hint):
            kwargs[field.name] = _apply(hint, values, current)
        elif values.get(field.name) is not None:
            kwargs[field.name] = values[field.name]
        elif base is not None:
            kwargs[field.name] = current
    return cls(**kwargs)


def main(algorithms: list[str], description: str, argv: list[str] | None = None) -> dict[str, Any]:
    parser = build_parser(algorithms, description)
    args = parser.parse_args(argv)
    command = shlex.join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])])
    try:
        trainer = _trainer(args, algorithms, command)
    except (
        ValueError,
        FileExistsError,
        FileNotFoundError,
        NotADirectoryError,
        RunClaimed,
    ) as error:
        # The flags parsed; what they ask for is refused. The message names the flag, and a
        # page of usage above it would bury it.
        parser.exit(2, f"{parser.prog}: error: {error}\n")
    try:
        report = trainer.train()
    except RunClaimed as error:
        parser.exit(2, f"{parser.prog}: error: {error}\n")
    except NonFiniteLossError as error:
        parser.exit(1, f"{parser.prog}: error: {error}\n")
    except KeyboardInterrupt:
        # The trainer has saved last.pt at a batch end, or (a second Ctrl-C) left the last
        # checkpoint as it was: either way the run continues from there.
        parser.exit(130, f"\n{parser.prog}: stopped; continue with --resume {trainer.out_dir}\n")
    print(format_report(report, trainer.out_dir))
    return report


def trainer_from_flags(algorithms: list[str], argv: list[str], **trainer_options: Any) -> Trainer:
    """The :class:`Trainer` that ``main`` builds from these flags: a new run, or with
    ``--resume DIR`` the run in ``DIR`` continued.

    ``trainer_options`` go to the trainer (e.g. ``on_eval`` for a hyperparameter search).
    """
    args = build_parser(algorithms, "").parse_args(argv)
    return _trainer(args, algorithms, shlex.join(argv), **trainer_options)


def _trainer(
    args: argparse.Namespace, algorithms: list[str], command: str, **trainer_options: Any
) -> Trainer:
    if args.resume is not None:
        return _resume_trainer(args, command, **trainer_options)
    if len(algorithms) > 1 and args.algorithm is None:
        raise ValueError(f"--algorithm is required (one of {', '.join(algorithms)})")
    return _new_trainer(args, algorithms, command, **trainer_options)


def format_report(report: dict[str, Any], out_dir: Path) -> str:
    lines = [
        f"{report['algorithm']} on {report['scenario']} (N={report['n_agents']}, seed "
        f"{report['seed']}): {report['frames']:,} frames at {report['frames_per_second']:,.0f} "
        f"frames/s",
        f"final evaluation, {report['episodes']} greedy episodes of the best checkpoint "
        f"(frame {report['best_checkpoint_frames']:,}):",
    ]
    for name, stats in report["metrics"].items():
        lines.append(f"  {name:>20}: {stats['mean']:9.3f} ± {stats['std']:.3f}")
    outputs = ["eval.json", "curves.csv", "learning_curve.png", "checkpoints/"]
    if not (out_dir / "learning_curve.png").is_file():
        outputs[2] = "no learning_curve.png: the plot extra (matplotlib) draws it"
    lines.append(f"outputs in {out_dir} ({', '.join(outputs)})")
    return "\n".join(lines)


def configs_from_flags(algorithms: list[str], argv: list[str]) -> tuple[str, TrainConfig, Any]:
    """``(algorithm, train_config, algorithm_config)`` that these flags give a new run today."""
    return _configs(build_parser(algorithms, "").parse_args(argv), algorithms)


def _configs(args: argparse.Namespace, algorithms: list[str]) -> tuple[str, TrainConfig, Any]:
    algorithm = getattr(args, "algorithm", None) or algorithms[0]
    spec = ALGORITHMS[algorithm]
    # A flag of another algorithm's settings would be dropped without a trace in config.json.
    foreign = _field_names(*(ALGORITHMS[name].config_cls for name in algorithms)) - _field_names(
        TrainConfig, spec.config_cls
    )
    given = sorted(_flag(name) for name in foreign if getattr(args, name, None) is not None)
    if given:
        raise ValueError(f"{', '.join(given)}: not a setting of {algorithm}")
    values = dict(PRESETS.get(args.preset, {}) if args.preset else {})
    values.update({k: v for k, v in vars(args).items() if v is not None})
    if args.actions is not None:
        values["continuous_actions"] = args.actions == "continuous"
    train_config = _apply(TrainConfig, values, TrainConfig())
    train_config.scenario_kwargs = dict(args.scenario_kwarg)
    algo_config = _apply(spec.config_cls, values, spec.config_cls())
    algo_config.validate()
    # Only the flags given: a preset or a default that goes unused is no claim about the run.
    unused = [
        f"{_flag(name)} ({why})"
        for name, why in algo_config.unused_settings().items()
        if getattr(args, name, None) is not None
    ]
    if unused:
        raise ValueError(f"would have no effect, so it is refused: {'; '.join(sorted(unused))}")
    return algorithm, train_config, algo_config


def _new_trainer(
    args: argparse.Namespace, algorithms: list[str], command: str, **trainer_options: Any
) -> Trainer:
    algorithm, train_config, algo_config = _configs(args, algorithms)
    spec = ALGORITHMS[algorithm]
    out = args.out or Path("runs") / (
        f"{algorithm}_{train_config.scenario}_N{train_config.n_agents}_s{train_config.seed}"
    )
    return Trainer(
        train_config,
        lambda env: spec.recipe_cls(env, algo_config, device=train_config.device),
        out,
        algorithm=algorithm,
        algorithm_config=algo_config.to_dict(),
        command=command,
        **trainer_options,
    )


def _resume_trainer(args: argparse.Namespace, command: str, **trainer_options: Any) -> Trainer:
    algorithm, train_config, algo_config, saved = load_run_configs(args.resume)
    requested = getattr(args, "algorithm", None)
    if requested is not None and requested != algorithm:
        raise ValueError(
            f"--algorithm {requested} does not match the {algorithm} run in {args.resume}"
        )
    given = {
        name
        for name, value in vars(args).items()
        if value not in (None, []) and name not in ("resume", "algorithm")
    }
    refused = sorted(given - set(RESUME_OVERRIDES))
    if refused:
        raise ValueError(
            "--resume continues the run with the configuration saved in its config.json; it "
            f"can change only {', '.join(_flag(n) for n in RESUME_OVERRIDES)}, not "
            f"{', '.join(_flag(n) for n in refused)}"
        )
    for name in RESUME_OVERRIDES:
        if getattr(args, name, None) is not None:
            setattr(train_config, name, getattr(args, name))
    spec = ALGORITHMS[algorithm]
    return Trainer(
        train_config,
        lambda env: spec.recipe_cls(env, algo_config, device=train_config.device),
        args.resume,
        algorithm=algorithm,
        algorithm_config=algo_config.to_dict(),
        resume=True,
        command=saved.get("command", command),
        **trainer_options,
    )
