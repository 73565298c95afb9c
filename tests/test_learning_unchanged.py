"""benchmarks/learning_unchanged.py: a change against the same seed, measured by seed noise."""

from __future__ import annotations

import pytest
from scripts import load_script
from test_plateau_escape import write_curves


def test_a_change_is_judged_against_the_gaps_between_seeds(tmp_path):
    script = load_script("benchmarks/learning_unchanged.py")
    frames = [100_000, 200_000, 300_000, 1_100_000]
    seed0, seed1 = "cdc_formation_N4_s0", "cdc_formation_N4_s1"
    close, far = "cdc-close_formation_N4_s0_f1100000", "cdc-far_formation_N4_s0"
    write_curves(tmp_path / seed0, list(zip(frames, [-20.0, -10.0, -5.0, 0.0])))
    write_curves(tmp_path / seed1, list(zip(frames, [-21.0, -12.0, -5.0, 0.0])))
    write_curves(tmp_path / close, list(zip(frames, [-20.5, -11.0, -5.0, -99.0])))
    write_curves(tmp_path / far, list(zip(frames, [-20.0, -14.0, -9.0, 0.0])))
    close = script.compare(close, [seed0, seed1], 1_000_000, tmp_path)
    # Seeds differ by (1 + 2 + 0) / 3 = 1; the evaluation past --frames is left out.
    assert close["gaps_between_reference_seeds"] == {f"{seed0} vs {seed1}": 1.0}
    assert close["gap_to_same_seed_reference"] == 0.5 and close["within_seed_noise"]
    far = script.compare(far, [seed0, seed1], 1_000_000, tmp_path)
    assert far["gap_to_same_seed_reference"] == pytest.approx(2.667, abs=1e-3)
    assert not far["within_seed_noise"]
    with pytest.raises(FileNotFoundError, match="missing"):
        script.compare("absent_formation_N4_s0", [seed0, seed1], 1_000_000, tmp_path)
    with pytest.raises(ValueError, match="two reference"):
        script.compare(close["candidate"], [seed0], 1_000_000, tmp_path)
    # The same-seed reference is the first, and must be of the candidate's seed.
    with pytest.raises(ValueError, match="is not of cdc-far_formation_N4_s0's seed"):
        script.compare("cdc-far_formation_N4_s0", [seed1, seed0], 1_000_000, tmp_path)
