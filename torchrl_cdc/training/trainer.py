"""One trainer over any recipe: collection, learning, evaluation, checkpoints, resume, report.

Outputs in the run directory:

* ``config.json``: the full configuration (run and algorithm) and the code version;
* ``curves.csv``: training and evaluation curves (plus the chosen logger's own files in ``logs/``);
* ``checkpoints/last.pt`` (with the replay buffer, for resume; written after every evaluation
  and at least every ``checkpoint_every_seconds``) and ``checkpoints/best.pt`` (the policy with
  the best evaluation reward, as the paper reports its best model), and with
  ``keep_eval_policies`` a policy-only ``checkpoints/policy_<frames>.pt`` per evaluation;
* ``eval.json``: the final evaluation (``final_eval_episodes`` greedy episodes of the best model,
  and of the last one) with the measured frames/s;
* ``learning_curve.png``, with the ``plot`` extra (matplotlib).

Resume (``Trainer(..., resume=True)``) restores networks, targets, optimisers, exploration
state, the replay buffer, the frame count and the RNG states, and stops at the same frame
budget; it takes the configuration config.json records (other settings than
``RESUME_OVERRIDES`` are refused). While a trainer trains, its folder is claimed
(``training.lock``, see :mod:`~torchrl_cdc.training.run_lock`): a second trainer is refused.
Episodes in flight when the run was killed are not restored: the envs restart. What the killed
process logged after its checkpoint is dropped (``loggers.truncate_logs``), so the curves stay
increasing in frames. A run killed before its first checkpoint starts again.
Ctrl-C takes effect at the end of the batch, where ``last.pt`` is saved; ``best.pt`` changes
only together with the ``last.pt`` that counts it (through ``best.pt.pending``).

A non-finite loss or gradient norm stops training (:class:`NonFiniteLossError`) before the
update is applied; ``last.pt`` keeps the last good state and ``best.pt`` is never written from
a non-finite evaluation.
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import EnvBase
from torchrl.weight_update import SharedMemWeightSyncScheme

from torchrl_cdc.algorithms.base import NonFiniteLossError, OffPolicyRecipe, Recipe
from torchrl_cdc.envs import PRIMARY_METRIC, evaluate, task_of
from torchrl_cdc.keys import AGENTS
from torchrl_cdc.training.buffer_io import (
    LEGACY_BUFFER_FILE,
    replay_buffer_state,
    restore_replay_buffer,
    saved_buffer_state,
)
from torchrl_cdc.training.checkpoint import (
    eval_policy_name,
    load_checkpoint,
    one_line,
    rng_state,
    save_checkpoint,
    save_json,
    set_rng_state,
)
from torchrl_cdc.training.config import (
    RESUME_OVERRIDES,
    TrainConfig,
    update_autocast,
    usable_device,
)
from torchrl_cdc.training.loggers import (
    CurveWriter,
    check_logger_available,
    make_logger,
    truncate_logs,
)
from torchrl_cdc.training.plotting import plot_learning_curve
from torchrl_cdc.training.run_lock import claim

RecipeFactory = Callable[[EnvBase], Recipe]
# TorchRL logs every storage initialisation at INFO, which floods the progress bar.
logging.getLogger("torchrl").setLevel(logging.WARNING)


# A new best policy waits here until the last.pt that counts it is written (see _save).
_PENDING_BEST = "best.pt.pending"
# Held while a process trains the run (``run_lock.claim``), removed when it stops.
_LOCK = "training.lock"
# What a last.pt holds besides the optional replay buffer.
_TRAINING_STATE = frozenset(
    {"recipe", "frames_done", "best_eval_reward", "next_eval", "train_seconds", "rng"}
)

# What a run writes into its folder; a new run refuses a folder holding any of them.
_RUN_FILES = (
    "config.json",
    "curves.csv",
    "eval.json",
    "checkpoints/last.pt",
    "checkpoints/best.pt",
)

# Results written by the benchmarks are data, not code: a run that finishes while another run
# has just appended to runs.jsonl was still produced by clean code.
_NOT_CODE = ":(exclude)benchmarks/results"


def code_version(root: Path | None = None) -> dict[str, Any]:
    """The package version, git commit, and whether tracked code differs from that commit."""
    root = root or Path(__file__).resolve().parents[2]
    try:
        top, commit = subprocess.run(
            ["git", "rev-parse", "--show-toplevel", "HEAD"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.splitlines()
        if Path(top).resolve() != root.resolve():
            # Installed as a package (site-packages inside someone's repository, a .venv in
            # this one): that repository's commit says nothing about this code.
            raise OSError(f"{root} is not the root of a checkout")
        dirty = bool(
            subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", _NOT_CODE],
                cwd=root,
                capture_output=True,
                text=True,
                check=True,
            ).stdout.strip()
        )
    except (OSError, subprocess.CalledProcessError):
        commit, dirty = "unknown", False
    from torchrl_cdc import __version__

    return {"package": __version__, "commit": commit, "dirty": dirty}


def _free_name(path: Path) -> Path:
    """``path``, or ``<stem>_2<suffix>``, ``_3`` ... if taken: an archived result is never
    replaced (a run extended, cut back to its own budget and extended again archives twice at
    the same frame count)."""
    candidate, number = path, 1
    while candidate.exists():
        number += 1
        candidate = path.with_name(f"{path.stem}_{number}{path.suffix}")
    return candidate


class Trainer:
    """Train ``recipe_factory(env)`` on ``config`` and write everything to ``out_dir``."""

    def __init__(
        self,
        config: TrainConfig,
        recipe_factory: RecipeFactory,
        out_dir: str | Path,
        *,
        algorithm: str,
        algorithm_config: dict[str, Any],
        resume: bool = False,
        command: str = "",
        on_eval: Callable[[int, dict[str, dict[str, float]]], None] | None = None,
    ) -> None:
        """``on_eval(frames, metrics)`` is called after every periodic evaluation, once its
        ``last.pt`` is saved (a hyperparameter search reports them to its scheduler, which may
        stop the run there)."""
        config.validate()
        self.on_eval = on_eval
        # Taken once, when this process has loaded the code: the checkout may move on (a commit,
        # a pull) while a long run trains, and the records must name the code that ran.
        self.code_version = code_version()
        self.config = config
        self.out_dir = Path(out_dir)
        self.checkpoint_dir = self.out_dir / "checkpoints"
        self.algorithm = algorithm
        self.algorithm_config = algorithm_config
        self.command = command
        try:
            self.device = usable_device(config.device)
        except ValueError as error:
            again = f"--resume {self.out_dir} --device cpu" if resume else "--device cpu"
            raise ValueError(f"{error}; {again} trains on the CPU instead") from None
        requested_resume = resume
        self.resume = resume = self._check_out_dir(resume)

        torch.manual_seed(config.seed)
        self.env = self._make_env(config.num_envs, config.seed)
        self.eval_env = self._make_env(config.eval_episodes, config.seed + 10_000)
        self.recipe = recipe_factory(self.env)
        warmup = (
            self.recipe.schedule.warmup_frames if isinstance(self.recipe, OffPolicyRecipe) else 0
        )
        if config.frames <= warmup:
            raise ValueError(
                f"--frames {config.frames:,} is within the {warmup:,}-frame warm-up of random "
                "exploration, so no update would run: train longer, or use --preset tiny"
            )
        check_logger_available(config.logger)
        # Only once the task, the recipe and the logger's package are checked, so that bad
        # settings leave no folders.
        self.checkpoint_dir.mkdir(parents=True, exist_ok=True)
        self.config = config = config.with_recipe_defaults(self.recipe.train_defaults)
        self.primary_metric = PRIMARY_METRIC[task_of(config.scenario)]
        if requested_resume:
            self._refuse_another_experiment()
        with self._claim():  # refused here, before anything is written, if a run is live
            pass
        if requested_resume and not resume:
            print(
                f"--resume: {self.out_dir} was stopped before its first checkpoint; "
                "training it from the start with its saved configuration"
            )
            truncate_logs(self.out_dir, 0)
            (self.checkpoint_dir / _PENDING_BEST).unlink(missing_ok=True)

        self.frames_done = 0
        self.best_eval_reward = -math.inf
        self.best_frames: int | None = None
        self.next_eval = config.eval_every
        self.train_seconds = 0.0
        self._last_save = time.monotonic()
        self._last_saved_frames: int | None = None
        if resume:
            self._restore()
            self._record_resume_changes()
            truncate_logs(self.out_dir, self.frames_done)
        else:
            self._write_config()
        self.curves = CurveWriter(self.out_dir / "curves.csv")
        self.logger = make_logger(
            config.logger,
            self.out_dir,
            self.out_dir.name,
            config.wandb_project,
            self._full_config(),
            resume_step=self.frames_done if resume else None,
        )

    def _check_out_dir(self, resume: bool) -> bool:
        """Refuse to write over anything a run left in ``out_dir``; return whether there is a
        checkpoint to resume from."""
        blocking = next((p for p in (self.out_dir, *self.out_dir.parents) if p.exists()), None)
        if blocking is not None and not blocking.is_dir():
            raise NotADirectoryError(f"--out {self.out_dir}: {blocking} is a file, not a folder")
        if not resume:
            found = [name for name in _RUN_FILES if (self.out_dir / name).exists()]
            if found:
                raise FileExistsError(
                    f"{self.out_dir} already holds a run ({', '.join(found)}); resume it with "
                    "--resume or pick another --out"
                )
            return False
        if (self.checkpoint_dir / "last.pt").is_file():
            return True
        if not (self.out_dir / "config.json").is_file():
            raise FileNotFoundError(f"--resume: {self.out_dir} holds no run")
        if (self.out_dir / "eval.json").is_file():
            raise FileExistsError(
                f"--resume: {self.out_dir} is a finished run without its training state "
                "(checkpoints/last.pt; a results copy or a shipped policy), so there is nothing "
                "to continue; train a new run with another --out"
            )
        if (self.checkpoint_dir / "best.pt").is_file():
            # best.pt is promoted only with a last.pt: this run had one, and lost it.
            raise FileNotFoundError(
                f"--resume: {self.out_dir} has checkpoints/best.pt but no checkpoints/last.pt, "
                "so its training state is gone and it cannot be continued (training it again "
                "from the start would replace best.pt); evaluate its best policy with "
                "examples/evaluate.py, or train a new run with another --out"
            )
        return False

    def _refuse_another_experiment(self) -> None:
        """A resume continues the experiment its config.json records: only the settings of
        ``RESUME_OVERRIDES`` may differ (the CLI builds its configs from that file; a caller of
        this class could pass anything, and the run would go on as another experiment that
        config.json does not describe)."""
        saved = json.loads((self.out_dir / "config.json").read_text())
        if saved.get("algorithm") != self.algorithm:
            raise ValueError(
                f"--resume: {self.out_dir} is a {saved.get('algorithm')} run, not {self.algorithm}"
            )
        given = {"train": self.config.to_dict(), "algorithm_config": self.algorithm_config}
        differ = []
        for part, values in json.loads(json.dumps(given, default=str)).items():
            for name, value in values.items():
                recorded = saved[part].get(name, value)  # a field added since keeps its default
                if name not in RESUME_OVERRIDES and recorded != value:
                    differ.append(f"{name} ({recorded!r} in config.json, {value!r} given)")
        if differ:
            raise ValueError(
                f"--resume: {self.out_dir} continues with the configuration its config.json "
                f"records, which may change only {', '.join(RESUME_OVERRIDES)}; these differ: "
                + "; ".join(differ)
            )

    def _claim(self):
        return claim(self.out_dir / _LOCK, str(self.out_dir))

    def _env_factory(self, num_envs: int, seed: int) -> Callable[[], EnvBase]:
        return self.config.env_factory(num_envs, seed)

    def _make_env(self, num_envs: int, seed: int) -> EnvBase:
        return self._env_factory(num_envs, seed)()

    def _full_config(self) -> dict[str, Any]:
        return {
            "algorithm": self.algorithm,
            "train": self.config.to_dict(),
            "algorithm_config": self.algorithm_config,
            "code_version": self.code_version,
            "command": self.command,
        }

    def _write_config(self) -> None:
        save_json(self.out_dir / "config.json", self._full_config())

    def _make_collector(self, total_frames: int) -> Collector | MultiSyncCollector:
        policy = self.recipe.collector_policy
        if self.config.collector == "multisync":
            workers = self.config.collector_workers
            per_worker = max(self.config.num_envs // workers, 1)
            seeds = [self.config.seed + 100 * (i + 1) + self.frames_done for i in range(workers)]
            factories = [self._env_factory(per_worker, seed) for seed in seeds]
            return MultiSyncCollector(
                factories,
                policy,
                frames_per_batch=self.config.frames_per_batch,
                total_frames=total_frames,
                device=self.device,
                auto_register_policy_transforms=True,
                # Workers keep their own copy of the weights and take the learner's at each
                # update_policy_weights_(), never a half-written mix.
                weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
            )
        return Collector(
            self.env,
            policy,
            frames_per_batch=self.config.frames_per_batch,
            total_frames=total_frames,
            device=self.device,
            auto_register_policy_transforms=True,
        )

    # ------------------------------------------------------------------ loop
    def train(self) -> dict[str, Any]:
        with self._claim():
            return self._train()

    def _train(self) -> dict[str, Any]:
        remaining = self.config.frames - self.frames_done
        if remaining > 0:
            self._collect_and_learn(remaining)
        elif self._finished():
            # Evaluating it again would rewrite its recorded result, on whatever code runs now.
            print(
                f"{self.out_dir} has finished its {self.config.frames:,} frames: its recorded "
                "final evaluation (eval.json) follows, not recomputed; --frames above that "
                "extends the run, examples/evaluate.py evaluates it again",
                file=sys.stderr,
            )
            return json.loads((self.out_dir / "eval.json").read_text())
        return self._finish()

    def _finished(self) -> bool:
        """Whether this resumed run has trained its budget and recorded its final evaluation."""
        return (
            self.resume
            and self.frames_done >= self.config.frames
            and (self.out_dir / "eval.json").is_file()
        )

    def _collect_and_learn(self, remaining: int) -> None:
        collector = self._make_collector(remaining)
        recent_returns: deque[float] = deque(maxlen=20)
        progress = self._progress_bar()
        window_start, window_frames = time.perf_counter(), 0
        try:
            with self._stop_at_batch_end() as stop:
                batch_start = time.perf_counter()
                for batch in collector:
                    frames = batch.numel()
                    info = self._learn(batch, collector)
                    self.frames_done += frames
                    window_frames += frames
                    self.train_seconds += time.perf_counter() - batch_start
                    episode_return = _finished_episode_return(batch)
                    if episode_return is not None:
                        recent_returns.append(episode_return)
                    now = time.perf_counter()
                    last_batch = self.frames_done >= self.config.frames
                    due = self.frames_done >= self.next_eval
                    if now - window_start > 5.0 or due or last_batch:
                        fps = window_frames / max(now - window_start, 1e-9)
                        self._log_train_window(info, fps, recent_returns, progress)
                        window_start, window_frames = now, 0
                    if progress is not None:
                        progress.update(frames)
                    if self._evaluate_or_checkpoint():
                        window_start, window_frames = time.perf_counter(), 0
                    if stop.is_set():
                        # Between batches, where the saved state is the one an uninterrupted
                        # run passes through.
                        self._save_last()
                        raise KeyboardInterrupt
                    batch_start = time.perf_counter()
        finally:
            collector.shutdown()
            if progress is not None:
                progress.close()
        self._save_last()

    def _save_last(self) -> None:
        # Not when this batch's evaluation saved it: a second write of the buffer (hundreds of
        # MB) would change nothing.
        if self._last_saved_frames != self.frames_done:
            self._save("last.pt")

    @contextmanager
    def _stop_at_batch_end(self) -> Iterator[threading.Event]:
        """Ctrl-C (SIGINT) or SIGTERM (a scheduler's stop: SLURM, Kubernetes, ``timeout``)
        stops the run at the end of the current batch, after saving ``last.pt``; a second one
        stops at once, leaving the last checkpoint as it was (a state saved in the middle of an
        update would resume into another run)."""
        stop = threading.Event()
        if threading.current_thread() is not threading.main_thread():
            yield stop  # signal handlers can only be installed from the main thread
            return
        # Started in the background (``cmd &`` in a script, nohup), a run ignores SIGINT as the
        # shell made it: the shell shields it from the terminal's Ctrl-C, and so does the trainer.
        previous = {
            signum: signal.getsignal(signum)
            for signum in (signal.SIGINT, signal.SIGTERM)
            if signal.getsignal(signum) != signal.SIG_IGN
        }

        def request_stop(signum, frame) -> None:
            if stop.is_set():
                raise KeyboardInterrupt
            stop.set()
            print(
                f"\n{signal.Signals(signum).name}: stopping after this batch and saving "
                f"{self.checkpoint_dir / 'last.pt'} (again to stop now without saving)",
                flush=True,
            )

        for signum in previous:
            signal.signal(signum, request_stop)
        try:
            yield stop
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)

    def _progress_bar(self):
        if not self.config.progress_bar:
            return None
        from tqdm.auto import tqdm

        return tqdm(total=self.config.frames, initial=self.frames_done, unit="frames")

    def _learn(
        self, batch: TensorDictBase, collector: Collector | MultiSyncCollector
    ) -> dict[str, float]:
        """One update of the recipe on a collected batch, and the collector's weights after it."""
        frames = batch.numel()
        try:
            with update_autocast(self.config.precision, self.config.device):
                info = self.recipe.learn(batch)
        except NonFiniteLossError as error:
            raise NonFiniteLossError(
                f"training stopped at frame {self.frames_done + frames:,}: {error}. "
                f"{self.checkpoint_dir / 'last.pt'} keeps the last good state; nothing "
                "was written from the failed update"
            ) from error
        self.recipe.after_collection(frames)
        if info and self.config.collector == "multisync":
            collector.update_policy_weights_()
        return info

    def _log_train_window(
        self, info: dict[str, float], fps: float, recent_returns: deque[float], progress
    ) -> None:
        row = {"phase": "train", "frames": self.frames_done, "train/fps": round(fps, 1)}
        if recent_returns:
            row["train/episode_return"] = sum(recent_returns) / len(recent_returns)
        row.update({f"train/{k}": v for k, v in info.items()})
        self._log(row)
        if progress is not None:
            progress.set_postfix(
                fps=f"{fps:.0f}",
                ret=f"{row.get('train/episode_return', float('nan')):.2f}",
            )

    def _evaluate_or_checkpoint(self) -> bool:
        """Evaluate and save ``last.pt`` when an evaluation is due (then return True), else save
        ``last.pt`` when the last save is older than ``checkpoint_every_seconds``."""
        if self.frames_done >= self.next_eval:
            metrics = self._periodic_eval()
            while self.next_eval <= self.frames_done:
                self.next_eval += self.config.eval_every
            self._save("last.pt")
            # After the save: a scheduler that stops the run here keeps this evaluation's
            # state and its best policy (still pending until that last.pt).
            if self.on_eval is not None:
                self.on_eval(self.frames_done, metrics)
            return True
        if time.monotonic() - self._last_save > self.config.checkpoint_every_seconds:
            self._save("last.pt")
        return False

    def _periodic_eval(self) -> dict[str, dict[str, float]]:
        metrics = evaluate(self.recipe.policy, self.eval_env, self.config.eval_episodes)
        row = {"phase": "eval", "frames": self.frames_done}
        row.update({f"eval/{name}": stats["mean"] for name, stats in metrics.items()})
        self._log(row)
        if self.config.keep_eval_policies:
            save_checkpoint(
                self.checkpoint_dir / eval_policy_name(self.frames_done),
                {
                    "policy": self.recipe.policy.state_dict(),
                    "frames_done": self.frames_done,
                    "eval_metrics": metrics,
                },
            )
        reward = metrics["reward"]["mean"]
        if math.isfinite(reward) and reward > self.best_eval_reward:
            self.best_eval_reward, self.best_frames = reward, self.frames_done
            self._save(_PENDING_BEST, with_buffer=False)
        return metrics

    def _log(self, row: dict[str, Any]) -> None:
        self.curves.write(row)
        if self.logger is not None:
            for key, value in row.items():
                if key not in ("phase", "frames") and isinstance(value, (int, float)):
                    self.logger.log_scalar(key, value, step=self.frames_done)

    # ------------------------------------------------------------ checkpoint
    def _save(self, name: str, with_buffer: bool = True) -> None:
        payload = {
            "recipe": self.recipe.state_dict(),
            "policy": self.recipe.policy.state_dict(),
            "frames_done": self.frames_done,
            "best_eval_reward": self.best_eval_reward,
            "best_frames": self.best_frames,
            "next_eval": self.next_eval,
            "train_seconds": self.train_seconds,
            "rng": rng_state(),
        }
        if with_buffer and self.config.save_buffer and isinstance(self.recipe, OffPolicyRecipe):
            payload["replay_buffer"] = replay_buffer_state(self.recipe.replay_buffer)
        save_checkpoint(self.checkpoint_dir / name, payload)
        if "replay_buffer" in payload:
            (self.checkpoint_dir / LEGACY_BUFFER_FILE).unlink(missing_ok=True)
        if name == "last.pt":
            self._last_save = time.monotonic()
            self._last_saved_frames = self.frames_done
            # best.pt changes only once last.pt counts it: killed between the two files, a
            # resume keeps (or discards) the new best with the state it belongs to.
            pending = self.checkpoint_dir / _PENDING_BEST
            if pending.is_file():
                os.replace(pending, self.checkpoint_dir / "best.pt")

    def _restore(self) -> None:
        # On the CPU: load_state_dict places each state where its parameters are, except
        # Adam's step counts, which stay on the CPU as in a fresh run (on CUDA they would cost
        # a device sync per parameter and step).
        path = self.checkpoint_dir / "last.pt"
        state = load_checkpoint(path)
        missing = sorted(_TRAINING_STATE - state.keys())
        if missing:
            raise ValueError(
                f"--resume: {path} is not a training checkpoint (it has no {', '.join(missing)}): "
                "a policy-only file (best.pt, policy_*.pt, a shipped policy) cannot be continued"
            )
        try:
            self.recipe.load_state_dict(state["recipe"])
        except RuntimeError as error:
            raise ValueError(
                f"--resume: {path} does not fit the networks {self.out_dir / 'config.json'} "
                f"describes: {one_line(error)}"
            ) from None
        self.frames_done = int(state["frames_done"])
        self.best_eval_reward = float(state["best_eval_reward"])
        self.best_frames = state.get("best_frames")
        self.next_eval = int(state["next_eval"])
        pending = self.checkpoint_dir / _PENDING_BEST
        if pending.is_file():
            # Killed after an evaluation's new best and before its last.pt, or between last.pt
            # and the promotion: only the second belongs to the restored state.
            if load_checkpoint(pending)["frames_done"] == self.best_frames:
                os.replace(pending, self.checkpoint_dir / "best.pt")
            else:
                pending.unlink()
        self.train_seconds = float(state["train_seconds"])
        set_rng_state(state["rng"])
        if isinstance(self.recipe, OffPolicyRecipe):
            buffer = saved_buffer_state(state, self.checkpoint_dir / "last.pt")
            if buffer is not None:
                restore_replay_buffer(self.recipe.replay_buffer, buffer)
            else:
                print(
                    f"--resume: {self.checkpoint_dir / 'last.pt'} holds no replay buffer (the "
                    "run was saved with --no-save-buffer): updates resume at once on the "
                    "transitions collected from now on, so this run departs from an "
                    "uninterrupted one",
                    file=sys.stderr,
                )

    def _record_resume_changes(self) -> None:
        """A resume with a new ``frames`` extends the run, one with a new ``device`` moves it,
        and one from another commit (or a dirty checkout) trains on with other code;
        config.json keeps the history of all three."""
        config_path = self.out_dir / "config.json"
        saved = json.loads(config_path.read_text())
        # The collector finishes the batch that crosses the budget, so a finished run can hold
        # more frames than its own budget (IPPO's 6,000-frame batches: 2,502,000 of 2.5M).
        own_budget = self.config.frames == saved["train"]["frames"]
        if self.frames_done > self.config.frames and not own_budget:
            raise ValueError(
                f"--frames {self.config.frames:,} is below the {self.frames_done:,} frames "
                f"{self.out_dir} has already trained"
            )
        if self._finished():
            return  # nothing will train, on any code or device
        changed = False
        for name, history in (("frames", "budget_changes"), ("device", "device_changes")):
            old, new = saved["train"][name], getattr(self.config, name)
            if old == new:
                continue
            saved.setdefault(history, []).append(
                {
                    "at_frames": self.frames_done,
                    f"from_{name}": old,
                    f"to_{name}": new,
                    "code_version": self.code_version,
                }
            )
            saved["train"][name] = new
            changed = True
        code_changes = saved.get("code_changes", [])
        previous_code = (
            code_changes[-1]["to_code_version"] if code_changes else saved["code_version"]
        )
        if self.code_version != previous_code:
            saved.setdefault("code_changes", []).append(
                {
                    "at_frames": self.frames_done,
                    "from_code_version": previous_code,
                    "to_code_version": self.code_version,
                }
            )
            changed = True
        finished = self.out_dir / "eval.json"
        if self.config.frames > self.frames_done and finished.is_file():
            # An extension keeps the shorter budget's result, and until it finishes, no
            # eval.json says the run is done.
            archived = _free_name(finished.with_name(f"eval_{self.frames_done}.json"))
            os.replace(finished, archived)
            saved["budget_changes"][-1]["previous_result"] = archived.name
            changed = True
        if changed:
            save_json(config_path, saved)

    # ---------------------------------------------------------------- finish
    def _finish(self) -> dict[str, Any]:
        last_metrics = evaluate(
            self.recipe.policy, self._final_env(), self.config.final_eval_episodes
        )
        best_path = self.checkpoint_dir / "best.pt"
        if best_path.is_file():
            best_state = load_checkpoint(best_path)
            self.recipe.policy.load_state_dict(best_state["policy"])
            best_metrics = evaluate(
                self.recipe.policy, self._final_env(), self.config.final_eval_episodes
            )
            best_frames = int(best_state["frames_done"])
        else:
            best_metrics, best_frames = last_metrics, self.frames_done
        report = {
            "algorithm": self.algorithm,
            "scenario": self.config.scenario,
            "n_agents": self.config.n_agents,
            "seed": self.config.seed,
            "frames": self.frames_done,
            "episodes": self.config.final_eval_episodes,
            "primary_metric": self.primary_metric,
            "metrics": best_metrics,
            "best_checkpoint_frames": best_frames,
            "last_metrics": last_metrics,
            "train_seconds": round(self.train_seconds, 2),
            "frames_per_second": round(self.frames_done / max(self.train_seconds, 1e-9), 1),
            "code_version": self.code_version,
            "command": self.command,
        }
        save_json(self.out_dir / "eval.json", report)
        if (self.out_dir / "curves.csv").exists():
            plot_learning_curve(
                self.out_dir / "curves.csv",
                self.out_dir / "learning_curve.png",
                title=f"{self.algorithm} on {self.config.scenario}, N={self.config.n_agents}",
            )
        if (
            self.logger is not None
            and hasattr(self.logger, "experiment")
            and self.config.logger == "wandb"
        ):
            self.logger.experiment.finish()
        return report

    def _final_env(self) -> EnvBase:
        return self._make_env(self.config.final_eval_episodes, self.config.seed + 20_000)


def _finished_episode_return(batch: TensorDictBase) -> float | None:
    done = batch.get(("next", "done"))
    key = ("next", *AGENTS.episode_reward)
    if key not in batch.keys(include_nested=True) or not done.any():
        return None
    returns = batch.get(key).mean(dim=(-2, -1))
    return float(returns[done.squeeze(-1)].mean())
