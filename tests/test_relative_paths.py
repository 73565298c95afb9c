"""benchmarks/relative_paths.py: machine paths of runs become repository-relative, URLs stay."""

from __future__ import annotations

import pytest
from scripts import load_script


def test_absolute_run_paths_become_relative_and_urls_stay():
    script = load_script("benchmarks/relative_paths.py")
    assert script.relative("--out /home/u/checkout/runs/compare/x") == "--out runs/compare/x"
    assert script.relative('"/a/b/runs/x"') == '"runs/x"'
    for kept in (
        "https://wandb.ai/me/proj/runs/abc123",
        "https://github.com/o/r/actions/runs/42",
        "file:///data/runs/x",
        "benchmarks/results/runs/x",
    ):
        assert script.relative(kept) == kept


def test_check_fails_when_a_file_would_change(tmp_path, monkeypatch, capsys):
    script = load_script("benchmarks/relative_paths.py")
    monkeypatch.setattr(script, "RESULTS", tmp_path / "benchmarks" / "results")
    script.RESULTS.mkdir(parents=True)
    record = script.RESULTS / "runs.jsonl"
    record.write_text('{"command": "--out /machine/checkout/runs/compare/x"}\n')
    monkeypatch.setattr("sys.argv", ["relative_paths.py", "--check"])
    with pytest.raises(SystemExit) as raised:
        script.main()
    assert raised.value.code == 1
    assert "benchmarks/results/runs.jsonl" in capsys.readouterr().out
    assert "/machine/" in record.read_text()  # --check changes nothing
    monkeypatch.setattr("sys.argv", ["relative_paths.py"])
    script.main()
    assert record.read_text() == '{"command": "--out runs/compare/x"}\n'
    monkeypatch.setattr("sys.argv", ["relative_paths.py", "--check"])
    script.main()  # nothing left to change: exits normally


def test_scripts_record_paths_inside_the_checkout_relative_to_it(monkeypatch):
    load_script("benchmarks/relative_paths.py")  # puts benchmarks/ on the path
    import common

    checkout = common.ROOT
    assert common.repository_path(checkout / "runs" / "x") == "runs/x"
    assert common.repository_path(f"--out={checkout}/runs/x.json") == "--out=runs/x.json"
    for kept in ("/elsewhere/runs/x", "runs/x", "--episodes", "100", "--out=/elsewhere/x"):
        assert common.repository_path(kept) == kept
    monkeypatch.setattr("sys.argv", ["benchmarks/heat_kernel.py", "--graphs-from", str(checkout)])
    assert common.command() == "python benchmarks/heat_kernel.py --graphs-from ."
