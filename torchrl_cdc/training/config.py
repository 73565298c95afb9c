"""Run configuration shared by every recipe: task, budget, collection, evaluation, outputs."""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    from torchrl.envs import EnvBase

LOGGERS = ("csv", "wandb", "tensorboard", "none")
COLLECTORS = ("single", "multisync")
PRECISIONS = ("float32", "bfloat16")
DEFAULT_STEPS_PER_BATCH = 10


def update_autocast(precision: str, device: str) -> torch.autocast:
    """The autocast context a recipe's updates run under for ``TrainConfig.precision``."""
    return torch.autocast(
        torch.device(device).type, dtype=torch.bfloat16, enabled=precision == "bfloat16"
    )


def _parse_device(device: str | torch.device) -> torch.device:
    try:
        return torch.device(device)
    except RuntimeError as error:
        raise ValueError(f"device {device!r} is not a torch device ({error})") from None


def usable_device(device: str | torch.device) -> torch.device:
    """``device`` as a ``torch.device``, or a ``ValueError`` saying why it can't be used here."""
    resolved = _parse_device(device)
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(
            f"device {str(device)!r}: CUDA is not available here (torch {torch.__version__})"
        )
    if resolved.type == "cuda" and (resolved.index or 0) >= torch.cuda.device_count():
        raise ValueError(
            f"device {str(device)!r}: this machine has {torch.cuda.device_count()} CUDA "
            "device(s), numbered from 0"
        )
    return resolved


# What env_factory passes make_env itself: a task option of the same name would clash.
_RUN_SETTINGS_OF_THE_ENV = frozenset(
    {"n_agents", "num_envs", "seed", "device", "continuous_actions", "max_steps"}
)
# What a resume may change: the budget, the device and where the run reports (the first two
# are noted in config.json). Anything else would silently make the resumed run a different
# experiment from the one its config.json records.
RESUME_OVERRIDES = ("frames", "device", "logger", "wandb_project", "progress_bar")


@dataclass
class TrainConfig:
    """What to train on, for how long, and where to write it.

    ``num_envs * steps_per_batch`` frames are collected between learning phases; an off-policy
    recipe then makes one update per ``schedule.frames_per_update`` of them.
    ``steps_per_batch=None`` (the default) takes the recipe's ``train_defaults``, from Python as
    from the command line: CDC collects 100 x 1 (four updates of 512 after every 100 frames,
    ``CDC_SCHEDULE``), IPPO 100 x 60, and a recipe without one ``DEFAULT_STEPS_PER_BATCH``
    (MADDPG: 10 updates after every 1,000 frames).
    """

    scenario: str = "formation"
    n_agents: int = 4
    frames: int = 2_500_000
    seed: int = 0
    num_envs: int = 100
    steps_per_batch: int | None = None
    continuous_actions: bool = True
    max_steps: int | None = None
    device: str = "cpu"
    # "bfloat16" runs the updates under torch.autocast (parameters, optimiser state, collection
    # and evaluation stay float32). It pays only where the device multiplies bfloat16 natively.
    precision: str = "float32"
    collector: str = "single"
    collector_workers: int = 2
    eval_every: int = 100_000
    eval_episodes: int = 50
    final_eval_episodes: int = 100
    logger: str = "csv"
    wandb_project: str = "torchrl-cdc"
    # The replay buffer in last.pt (up to ~250 MB): without it a resume is not exact, its
    # updates restart on the transitions collected after the resume.
    save_buffer: bool = True
    # A policy-only checkpoint per evaluation (checkpoints/policy_<frames>.pt, about 90 kB
    # each): best.pt follows the evaluation reward, as the paper's best model does, and these
    # keep every other evaluated point re-evaluable (e.g. one whose success was higher).
    keep_eval_policies: bool = True
    # last.pt is also written at least this often (besides after every evaluation), so a kill
    # loses a bounded time whatever the team size.
    checkpoint_every_seconds: float = 300.0
    progress_bar: bool = True
    scenario_kwargs: dict[str, Any] = field(default_factory=dict)

    def env_factory(
        self,
        num_envs: int,
        seed: int,
        *,
        n_agents: int | None = None,
        device: str | None = None,
    ) -> Callable[[], EnvBase]:
        """A picklable factory of this run's env (so it also serves collector workers)."""
        from torchrl_cdc.envs import make_env

        return functools.partial(
            make_env,
            self.scenario,
            n_agents if n_agents is not None else self.n_agents,
            num_envs,
            seed=seed,
            device=device or self.device,
            continuous_actions=self.continuous_actions,
            max_steps=self.max_steps,
            **self.scenario_kwargs,
        )

    @property
    def frames_per_batch(self) -> int:
        if self.steps_per_batch is None:
            raise ValueError("steps_per_batch is None until with_recipe_defaults() resolves it")
        return self.num_envs * self.steps_per_batch

    def with_recipe_defaults(self, train_defaults: Mapping[str, Any]) -> TrainConfig:
        """A copy with the fields left at ``None`` taken from a recipe's ``train_defaults``."""
        values = {
            name: value for name, value in train_defaults.items() if getattr(self, name) is None
        }
        resolved = replace(self, **values)
        if resolved.steps_per_batch is None:
            resolved.steps_per_batch = DEFAULT_STEPS_PER_BATCH
        resolved.validate()
        return resolved

    def validate(self) -> None:
        _parse_device(self.device)  # the name only: a CUDA run's config is read on CPUs too
        reserved = sorted(set(self.scenario_kwargs) & _RUN_SETTINGS_OF_THE_ENV)
        if reserved:
            flags = ", ".join(f"--{name.replace('_', '-')}" for name in reserved)
            raise ValueError(
                f"scenario_kwargs {reserved} are settings of the run, not of the task: set them "
                f"with {flags}"
            )
        positive = ("n_agents", "frames", "num_envs", "steps_per_batch", "eval_every")
        for name in positive:
            if getattr(self, name) is not None and getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.eval_episodes <= 0 or self.final_eval_episodes <= 0:
            raise ValueError("eval_episodes and final_eval_episodes must be positive")
        if self.logger not in LOGGERS:
            raise ValueError(f"logger must be one of {LOGGERS}, got {self.logger!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.collector not in COLLECTORS:
            raise ValueError(f"collector must be one of {COLLECTORS}, got {self.collector!r}")
        if not self.checkpoint_every_seconds > 0:
            raise ValueError(
                f"checkpoint_every_seconds must be positive, got {self.checkpoint_every_seconds}"
            )
        if self.collector_workers <= 0:
            raise ValueError("collector_workers must be positive")
        default_workers = TrainConfig.collector_workers
        if self.collector != "multisync" and self.collector_workers != default_workers:
            # Recorded in config.json, it would claim a parallelism the run never had.
            raise ValueError(
                f"collector_workers applies to the multisync collector only; the {self.collector} "
                "collector steps every env in this process: drop it or add --collector multisync"
            )
        if self.collector == "multisync" and self.num_envs % self.collector_workers:
            # Each worker steps num_envs // workers envs: the rest would silently not run, and
            # the batches would no longer hold num_envs x steps_per_batch frames.
            raise ValueError(
                f"num_envs ({self.num_envs}) must be a multiple of collector_workers "
                f"({self.collector_workers}) with the multisync collector"
            )
        if self.max_steps is not None and self.max_steps <= 0:
            raise ValueError("max_steps must be positive")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
