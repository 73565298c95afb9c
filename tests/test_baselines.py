"""Baselines (MADDPG, IPPO) and CDC's ablation switches run through the same trainer."""

from __future__ import annotations

import json

import pytest

from torchrl_cdc.training import cli


@pytest.mark.parametrize("algorithm", ["maddpg", "ippo"])
@pytest.mark.parametrize("actions", ["continuous", "discrete"])
def test_baseline_tiny_run(tmp_path, algorithm, actions):
    out = tmp_path / f"{algorithm}_{actions}"
    extra = ["--steps-per-batch", "30"] if algorithm == "ippo" else []
    report = cli.main(
        ["maddpg", "ippo"],
        "test",
        [
            "--algorithm",
            algorithm,
            "--preset",
            "tiny",
            "--out",
            str(out),
            "--actions",
            actions,
            *extra,
        ],
    )
    assert report["algorithm"] == algorithm
    saved = json.loads((out / "eval.json").read_text())
    assert saved["metrics"]["reward"]["mean"] < 0
    assert (out / "checkpoints" / "best.pt").is_file()


@pytest.mark.parametrize(
    "flags",
    [
        ["--weighting", "softmax"],
        ["--weighting", "mean"],
        ["--weighting", "knn"],
        ["--weighting", "self"],
        ["--weighting", "heat_fixed", "--fixed-time", "2.0"],
        ["--critic", "mlp"],
        ["--delta", "0.01"],
        ["--time-step", "1.0"],
    ],
)
def test_cdc_ablation_switches(tmp_path, flags):
    out = tmp_path / "ablation"
    cli.main(["cdc"], "test", ["--preset", "tiny", "--out", str(out), "--frames", "1500", *flags])
    config = json.loads((out / "config.json").read_text())["algorithm_config"]
    name = flags[0].lstrip("-").replace("-", "_")
    expected = type(config[name])(flags[1])
    assert config[name] == expected


def test_time_step_sets_the_actors_search_grid():
    import torch

    from torchrl_cdc.algorithms.cdc import CDCConfig, CDCRecipe
    from torchrl_cdc.envs import make_env

    env = make_env("formation", 3, 2, seed=0)
    recipe = CDCRecipe(env, CDCConfig(time_step=1.0))
    grids = [buffer for name, buffer in recipe.actor.named_buffers() if name.endswith("times")]
    assert len(grids) == 1
    torch.testing.assert_close(grids[0], torch.arange(1.0, 301.0, dtype=grids[0].dtype))
    with pytest.raises(ValueError, match="time_step must be positive"):
        CDCConfig(time_step=0.0).validate()
