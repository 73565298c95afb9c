"""benchmarks/report.py: the Table-1 layout from run records."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from scripts import load_script
from test_plateau_escape import write_curves

BASELINES = ("maddpg", "ippo-norm-adv")

ROOT = Path(__file__).resolve().parents[1]


def load_report(results: Path):
    module = load_script("benchmarks/report.py")
    module.RESULTS, module.RECORDS = results, results / "runs.jsonl"
    return module


def record(variant: str, seed: int, success: float, frames: int = 2_500_000, **extra) -> dict:
    return {
        "run": f"{variant}_formation_N4_s{seed}",
        "variant": variant,
        "scenario": "formation",
        "n_agents": 4,
        "seed": seed,
        "frames": frames,
        "code_version": {"commit": "0123456789abcdef"},
        "metrics": {"reward": {"mean": -5.0 - seed}, "success": {"mean": success}},
        "command": "python examples/train_cdc.py --seed 0",
        **extra,
    }


def test_rows_by_variant_and_budget(tmp_path):
    report = load_report(tmp_path)
    records = [
        record("cdc", 0, 0.2),
        record("cdc", 1, 0.4),
        record("maddpg", 0, 0.0),
        record(
            "cdc",
            1,
            0.9,
            frames=3_500_000,
            protocol_budget=False,
            reproduce="python benchmarks/compare.py --frames 3500000 --extend",
        ),
    ]
    (tmp_path / "runs.jsonl").write_text("\n".join(json.dumps(r) for r in records) + "\n")
    report.main()
    lines = (tmp_path / "README.md").read_text().splitlines()
    rows = {line.split(" | ")[0]: line for line in lines if line.startswith("| ")}
    assert "| 2 | 2,500,000 | -5.50 ± 0.50 | – | 0.30 ± 0.10 |" in rows["| cdc"]
    assert rows["| maddpg"].endswith("| -5.00 | – | 0.00 |")  # one seed: no spread
    commands = "\n".join(lines)
    assert "compare.py --algorithms maddpg --scenarios formation --n-agents 4 --seeds 0" in commands
    # A run at another budget has its row, and its command, on the other page only.
    assert "| cdc (3,500,000 frames)" not in rows and "3500000" not in commands
    other = (tmp_path / "other_budgets.md").read_text()
    other_rows = {
        line.split(" | ")[0]: line for line in other.splitlines() if line.startswith("| ")
    }
    assert "| 1 | 3,500,000 | -6.00 | – | 0.90 |" in other_rows["| cdc (3,500,000 frames)"]
    assert "| cdc" not in other_rows and "compare.py --frames 3500000 --extend" in other


def write_records(results: Path, records: list[dict]) -> list[str]:
    (results / "runs.jsonl").write_text("\n".join(json.dumps(r) for r in records) + "\n")
    report = load_report(results)
    report.main()
    return (results / "README.md").read_text().splitlines()


def target_line(lines: list[str], start: str) -> str:
    matches = [line for line in lines if line.strip().startswith(start)]
    assert len(matches) == 1, (start, matches)
    return matches[0]


def test_targets_judged_from_protocol_runs_only(tmp_path):
    cdc = [record("cdc", seed, success) for seed, success in enumerate((0.9, 1.0, 0.98))]
    baselines = [record(name, seed, 0.0) for name in BASELINES for seed in range(3)]
    extended = record("cdc", 0, 0.0, frames=3_500_000, protocol_budget=False)
    lines = write_records(tmp_path, [*cdc, *baselines, extended])
    success = target_line(lines, "- formation, N = 4: holds;")
    assert "0.96 ± 0.04 against 0.95" in success
    ahead = target_line(lines, "- formation, N = 4 (success): holds;")
    assert "provisional" not in ahead
    assert "line, N = 4: no CDC run yet." in "\n".join(lines)


def test_targets_fail_and_stay_provisional_with_few_seeds(tmp_path):
    records = [
        record("cdc", 0, 0.1),
        record("cdc", 1, 0.5),
        record("maddpg", 0, 0.2),
        record("ippo-norm-adv", 0, 0.0),
        record("cdc-mean", 0, 0.3),
    ]
    lines = write_records(tmp_path, records)
    assert "does not hold (provisional); success 0.30 ± 0.20 (2 of 3 seeds)" in target_line(
        lines, "- formation, N = 4: "
    )
    # 0.30 ± 0.20 over two seeds against one seed's 0.20: within one standard error, no lead.
    ahead = target_line(lines, "- formation, N = 4 (success): ")
    assert "does not hold (provisional)" in ahead
    assert ahead.endswith("Reward: cdc -5.50 ± 0.50, maddpg -5.00, ippo-norm-adv -5.00.")
    # The ablation is compared with the heat kernel on the seeds both have: seed 0 only.
    ablation = target_line(lines, "- cdc-mean, seeds [0]: ")
    assert (
        "does not hold (provisional), behind (one seed, no spread to judge it by); cdc 0.10"
        in ablation
    )
    not_run = target_line(lines, "- no run yet: ")
    assert "cdc-knn" in not_run and "cdc-mean" not in not_run


def test_target_cannot_be_judged_without_baselines(tmp_path):
    pack = record("cdc", 0, 0.0)
    pack.update(scenario="pack", run="cdc_pack_N4_s0", metrics={"targets_caught": {"mean": 5.0}})
    lines = write_records(tmp_path, [pack])
    assert "pack, N = 4: cannot be judged, no maddpg, ippo-norm-adv run." in "\n".join(lines)


def test_commands_name_the_start_commit_of_a_resumed_run_and_uncommitted_code(tmp_path):
    resumed = record("cdc", 0, 0.2, code_version={"commit": "b" * 40, "dirty": True})
    saved = tmp_path / "runs" / resumed["run"]
    saved.mkdir(parents=True)
    (saved / "config.json").write_text(json.dumps({"code_version": {"commit": "a" * 40}}))
    lines = write_records(tmp_path, [resumed, record("maddpg", 0, 0.0)])
    text = "\n".join(lines)
    assert "started at commit aaaaaaaaaa, finished at commit bbbbbbbbbb with uncommitted" in text
    assert "(commit 0123456789)" in text


def test_paper_budget_targets_need_every_seed_and_compare_on_shared_seeds(tmp_path):
    cdc = [record("cdc", seed, success) for seed, success in enumerate((1.0, 0.99, 0.65))]
    mean = [record("cdc-mean", seed, 0.5) for seed in (0, 1)]
    lines = write_records(tmp_path, [*cdc, *mean])
    formation = target_line(lines, "- formation, N = 4, success ≥ 0.9")
    assert "does not hold;" in formation and "(seeds: 1.00, 0.99, 0.65)" in formation
    rival = target_line(lines, "- heat kernel ahead of cdc-mean (success, seeds [0, 1])")
    assert "holds (provisional); cdc 0.99 ± 0.01, cdc-mean 0.50 ± 0.00;" in rival
    assert "ahead on 2 of 2 seeds; on reward level" in rival

    # One seed decides the mean, which is then no lead (0.995 against 0.5, one standard error
    # 0.5), and the reward points the other way: all of it is said.
    softmax = [record("cdc-softmax", 0, 1.0), record("cdc-softmax", 1, 0.0)]
    softmax[0]["metrics"]["reward"]["mean"] = -3.0
    softmax[1]["metrics"]["reward"]["mean"] = -4.0
    lines = write_records(tmp_path, [*cdc, *softmax])
    rival = target_line(lines, "- heat kernel ahead of cdc-softmax (success, seeds [0, 1])")
    assert "does not hold (provisional), level within one standard error;" in rival
    assert "ahead on 1 of 2 seeds; on reward behind" in rival
    # A gap within one standard error of the difference over seeds is no lead either way.
    softmax[0]["metrics"]["reward"]["mean"] = -4.0
    softmax[1]["metrics"]["reward"]["mean"] = -6.0
    lines = write_records(tmp_path, [*cdc, *softmax])
    rival = target_line(lines, "- heat kernel ahead of cdc-softmax (success, seeds [0, 1])")
    assert "on reward level within one standard error" in rival
    # One seed a side: the gap is named, and so is the lack of a spread to judge it by.
    lines = write_records(tmp_path, [cdc[0], softmax[0]])
    rival = target_line(lines, "- heat kernel ahead of cdc-softmax (success, seeds [0])")
    assert "on reward behind (one seed, no spread to judge it by)" in rival
    assert "- line, N = 4: no CDC run yet." in lines


def stored_in_float32(share: float) -> float:
    """A success share as an evaluation reads it back from a float32 tensor."""
    return float(torch.tensor(share, dtype=torch.float32))


def test_equal_success_stored_in_float32_is_no_lead(tmp_path):
    # The same true mean, 0.8167, from other seeds' shares: float32 rounding leaves a gap of
    # 2e-8, which is not a lead for the heat kernel, on any seed or against any baseline.
    cdc = [record("cdc", s, stored_in_float32(v)) for s, v in enumerate((0.80, 0.80, 0.85))]
    mean = [record("cdc-mean", s, stored_in_float32(v)) for s, v in enumerate((0.80, 0.81, 0.84))]
    lines = write_records(tmp_path, [*cdc, *mean])
    rival = target_line(lines, "- heat kernel ahead of cdc-mean (success, seeds [0, 1, 2])")
    assert "does not hold, level within one standard error;" in rival
    assert "ahead on 1 of 3 seeds" in rival
    ablation = target_line(lines, "- cdc-mean, seeds [0, 1, 2]:")
    assert ablation.strip().startswith("- cdc-mean, seeds [0, 1, 2]: does not hold, level")


def test_a_success_share_read_back_from_float32_meets_its_level(tmp_path):
    # 90 of 100 episodes, as a float32 share, is 0.8999999761581421: it meets 0.9; 89 does not.
    ninety, eighty_nine = stored_in_float32(0.9), stored_in_float32(0.89)
    assert ninety < 0.9
    lines = write_records(tmp_path, [record("cdc", seed, ninety) for seed in range(3)])
    assert target_line(lines, "- formation, N = 4, success ≥ 0.9").startswith(
        "- formation, N = 4, success ≥ 0.9 on average and ≥ 0.7 on every seed: holds;"
    )
    lines = write_records(tmp_path, [record("cdc", seed, eighty_nine) for seed in range(3)])
    assert "every seed: does not hold;" in target_line(lines, "- formation, N = 4, success ≥")
    shares = [stored_in_float32(share) for share in (0.94, 0.95, 0.96)]
    lines = write_records(tmp_path, [record("cdc", seed, v) for seed, v in enumerate(shares)])
    assert target_line(lines, "- formation, N = 4: holds;")


def write_success_curve(results: Path, run: str, success_by_frames: dict[int, float]) -> None:
    write_curves(results / "runs" / run, list(success_by_frames.items()), "eval/success")


def test_rival_lines_say_when_each_run_first_reached_the_success_level(tmp_path):
    # Both end at success 1.0: the verdict ties, and the frames to 0.9 tell them apart.
    cdc, mean = record("cdc", 0, 1.0), record("cdc-mean", 0, 1.0)
    # 90 of 100 episodes, as float32 stores it, counts as 0.9.
    cdc_success = {1_000_000: 0.5, 1_300_000: 0.8999999761581421, 2_500_000: 1.0}
    write_success_curve(tmp_path, cdc["run"], cdc_success)
    write_success_curve(tmp_path, mean["run"], {1_300_000: 0.89, 2_200_000: 0.95, 2_500_000: 1.0})
    lines = write_records(tmp_path, [cdc, mean, record("cdc-softmax", 0, 0.2)])
    rival = target_line(lines, "- heat kernel ahead of cdc-mean (success, seeds [0])")
    assert "does not hold (provisional), level (one seed, no spread to judge it by);" in rival
    assert rival.endswith("greedy success first ≥ 0.9 at cdc 1.3M, cdc-mean 2.2M.")
    # A run without curves on record, or one that never got there, says so.
    rival = target_line(lines, "- heat kernel ahead of cdc-softmax (success, seeds [0])")
    assert rival.endswith("at cdc 1.3M, cdc-softmax no curve.")
    write_success_curve(tmp_path, "cdc-softmax_formation_N4_s0", {2_500_000: 0.2})
    lines = write_records(tmp_path, [cdc, mean, record("cdc-softmax", 0, 0.2)])
    rival = target_line(lines, "- heat kernel ahead of cdc-softmax (success, seeds [0])")
    assert rival.endswith("at cdc 1.3M, cdc-softmax never.")


def test_another_schedule_is_judged_against_the_same_targets(tmp_path):
    candidate = "cdc-paper-schedule"
    cdc = [record("cdc", seed, 0.4) for seed in range(3)]
    lines = write_records(tmp_path, cdc)
    assert not any(candidate in line for line in lines)
    tried = [record(candidate, seed, success) for seed, success in enumerate((1.0, 0.9))]
    lines = write_records(tmp_path, [*cdc, *tried])
    line = target_line(lines, f"- with `{candidate}` (another schedule, not the default)")
    assert line.endswith(": holds (provisional); 0.95 ± 0.05 (2 of 3 seeds) (seeds: 1.00, 0.90).")
    tried.append(record(candidate, 2, 0.6))
    lines = write_records(tmp_path, [*cdc, *tried])
    line = target_line(lines, f"- with `{candidate}` (another schedule, not the default)")
    assert ": does not hold; " in line and "(seeds: 1.00, 0.90, 0.60)" in line
    formation = target_line(lines, "- formation, N = 4, success ≥ 0.9")
    assert ": does not hold; 0.40 ± 0.00" in formation  # the default's verdict is its own
    # Its rows are on the other-configurations page, the ablations' on the results page.
    lines = write_records(tmp_path, [*cdc, *tried, record("cdc-mean", 0, 0.5)])
    rows = {line.split(" | ")[0] for line in lines if line.startswith("| ")}
    assert {"| cdc", "| cdc-mean"} <= rows and f"| {candidate}" not in rows
    other = (tmp_path / "other_configurations.md").read_text().splitlines()
    assert any(line.startswith(f"| {candidate} | 3 | 2,500,000 |") for line in other)
    assert not any(line.startswith("| cdc |") for line in other)
    assert "[other_configurations.md](other_configurations.md)" in "\n".join(lines)


def test_one_command_per_row_for_all_its_seeds_and_a_link_to_the_screen(tmp_path):
    def reproduce(variant: str, seed: int, frames: int) -> str:
        return (
            f"python benchmarks/compare.py --algorithms {variant} --scenarios formation "
            f"--n-agents 4 --seeds {seed} --frames {frames}"
        )

    cdc = [record("cdc", s, 0.5, reproduce=reproduce("cdc", s, 2_500_000)) for s in (2, 0, 1)]
    screen = [
        record(
            "cdc-mean",
            s,
            0.3,
            frames=1_500_000,
            protocol_budget=False,
            reproduce=reproduce("cdc-mean", s, 1_500_000),
        )
        for s in (0, 1)
    ]
    lines = write_records(tmp_path, [*cdc, *screen])
    other = (tmp_path / "other_budgets.md").read_text().splitlines()
    commands = [line for line in lines + other if "benchmarks/compare.py --algorithms" in line]
    assert commands == [
        "- cdc: `python benchmarks/compare.py --algorithms cdc --scenarios formation "
        "--n-agents 4 --seeds 0 1 2` (commit 0123456789)",
        "- cdc-mean (1,500,000 frames): `python benchmarks/compare.py --algorithms cdc-mean "
        "--scenarios formation --n-agents 4 --seeds 0 1 --frames 1500000` (commit 0123456789)",
    ]
    page = "\n".join(lines)
    assert "[screen.md](screen.md)" in page and "[other_budgets.md](other_budgets.md)" in page


def test_heat_kernel_against_the_global_average_at_ten_agents(tmp_path):
    def at_ten(variant: str, seed: int, success: float) -> dict:
        run = record(variant, seed, success, frames=1_500_000)
        return {**run, "run": run["run"].replace("N4", "N10"), "n_agents": 10}

    lines = write_records(tmp_path, [record("cdc", 0, 1.0)])
    assert "- formation, N = 10: no CDC run yet." in lines
    cdc = [at_ten("cdc", seed, success) for seed, success in enumerate((0.9, 0.8, 1.0))]
    mean = [at_ten("cdc-mean", seed, 0.95) for seed in range(3)]
    lines = write_records(tmp_path, [*cdc, *mean])
    assert "- formation, N = 10: CDC success 0.90 ± 0.08." in lines
    rival = target_line(lines, "- heat kernel ahead of cdc-mean (success, seeds [0, 1, 2])")
    assert rival.startswith("  - heat kernel ahead of cdc-mean")
    assert "does not hold, level within one standard error;" in rival
    assert "  - heat kernel ahead of cdc-softmax: no run yet." in lines


def test_the_paper_line_pools_our_episodes_like_the_paper(tmp_path):
    # Two runs of unequal evaluations; the pooled spread must be the one over their episodes.
    episodes = {0: torch.tensor([-1.0, -3.0] * 50), 1: torch.tensor([-3.5, -4.5] * 150)}
    runs = []
    for seed, values in episodes.items():
        run = record("cdc", seed, 1.0)
        stats = {"mean": values.mean().item(), "std": values.std(correction=0).item()}
        run["metrics"] = {"reward": stats, "time": stats, "success": {"mean": 1.0, "std": 0.0}}
        copy = tmp_path / "runs" / run["run"]
        copy.mkdir(parents=True)
        (copy / "eval.json").write_text(json.dumps({"episodes": len(values)}))
        runs.append(run)
    every = torch.cat(list(episodes.values()))
    pooled = f"{every.mean():.2f} ± {every.std(correction=0):.2f}"
    lines = write_records(tmp_path, [*runs, record("maddpg", 0, 0.0)])
    paper = target_line(lines, "Paper (Table 1, ± over its 500 episodes): CDC reward −4.22")
    assert f"Ours, ± over all episodes: cdc (400 episodes) reward {pooled}, time {pooled}" in paper
    # The table's spread is over the seeds' means (-2 and -4); the episodes spread wider, and the
    # mean weighs the longer evaluation more.
    assert pooled == "-3.50 ± 1.09"
    assert any(line.startswith("| cdc | 2 | 2,500,000 | -3.00 ± 1.00 |") for line in lines)
    # A run whose evaluation was not copied cannot be pooled: no number is made up for it.
    assert "maddpg (– episodes) reward –, time –, success –." in paper


def test_the_scalable_grid_names_its_missing_cells_and_runs_from_uncommitted_code(tmp_path):
    def cell(task: str, n_agents: int, variant: str, seed: int, dirty: bool = False) -> dict:
        run = record(variant, seed, 0.5, frames=750_000 if task == "navigation" else 1_500_000)
        return {
            **run,
            "run": f"{variant}_{task}_N{n_agents}_s{seed}",
            "scenario": task,
            "n_agents": n_agents,
            "code_version": {"commit": "0123456789abcdef", "dirty": dirty},
            "metrics": {**run["metrics"], "targets_caught": {"mean": 1.0}},
        }

    report = load_report(tmp_path)
    records = [
        cell(task, n_agents, variant, seed)
        for (task, n_agents), variants in report.SCALABLE_GRID.items()
        for variant in variants
        for seed in range(3)
    ]
    assert len(report.SCALABLE_GRID) == 4 and "cdc-softmax" in report.SCALABLE_GRID["formation", 10]
    (grid,) = [line for line in write_records(tmp_path, records) if line.startswith("- The grid")]
    assert grid == (
        "- The grid (14 cells, 3 seeds each): complete. "
        "Runs from a checkout with uncommitted code changes: none."
    )
    short = [r for r in records if r["run"] != "cdc-softmax_formation_N10_s2"]
    short[0] = {**short[0], "code_version": {"commit": "0123456789abcdef", "dirty": True}}
    (grid,) = [line for line in write_records(tmp_path, short) if line.startswith("- The grid")]
    assert "short of seeds: cdc-softmax at formation N = 10 (2 of 3)." in grid
    assert grid.endswith(f"uncommitted code changes: {short[0]['run']}.")


def test_the_committed_results_page_fits_200_lines():
    page = ROOT / "benchmarks" / "results" / "README.md"
    assert len(page.read_text().splitlines()) <= 200


def test_every_link_of_the_committed_pages_resolves():
    import re

    results = ROOT / "benchmarks" / "results"
    for name in ("README.md", "analyses.md", "other_budgets.md", "other_configurations.md"):
        text = (results / name).read_text()
        targets = re.findall(r"\]\(([^)#]+)\)", text)
        assert targets, name
        missing = [t for t in targets if not (results / t).exists()]
        assert not missing, (name, missing)


def test_report_refuses_arguments_instead_of_rewriting_the_pages(tmp_path, capsys):
    report = load_report(tmp_path)
    with pytest.raises(SystemExit):
        report.main(["--help"])
    assert "runs.jsonl" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        report.main(["--out", "elsewhere.md"])
    assert "unrecognized arguments: --out" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_a_page_report_py_did_not_write_is_not_replaced(tmp_path):
    report = load_report(tmp_path)
    (tmp_path / "runs.jsonl").write_text(json.dumps(record("cdc", 0, 1.0)) + "\n")
    report.main([])
    first = (tmp_path / "README.md").read_text()
    report.main([])  # the same records: the same pages
    assert (tmp_path / "README.md").read_text() == first
    # Its own pages are rewritten: a new record shows up on them.
    records = [record("cdc", 0, 1.0), record("maddpg", 0, 0.0)]
    (tmp_path / "runs.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    report.main([])
    written = {page: (tmp_path / page).read_text() for page in report.PAGES}
    assert "| maddpg |" not in first and "| maddpg |" in written["README.md"]

    own = tmp_path / "other_budgets.md"
    own.write_text("# My notes\n\nnot a results page\n")
    with pytest.raises(SystemExit, match="other_budgets.md exists and was not written"):
        report.main([])
    assert own.read_text() == "# My notes\n\nnot a results page\n"
    assert (tmp_path / "README.md").read_text() == written["README.md"]  # nothing written
