"""Ship a finished run's best policy in the package: ``torchrl_cdc/pretrained/<name>/``.

Writes the run's ``config.json`` and ``eval.json`` and a ``checkpoints/best.pt`` holding only
the policy's weights (and the frame they were saved at), so the package carries a few hundred
kilobytes instead of a checkpoint with critic, optimisers and replay buffer.

    python benchmarks/export_pretrained.py runs/compare/cdc_formation_N4_s0 formation_N4

An existing ``<name>`` (a shipped policy) is replaced only with ``--force``.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
from pathlib import Path

from torchrl_cdc.pretrained import PRETRAINED_DIR
from torchrl_cdc.training.checkpoint import save_policy

sys.path.insert(0, str(Path(__file__).resolve().parent))

from relative_paths import relative  # noqa: E402


def export(run_dir: Path, name: str, force: bool = False) -> Path:
    if not (run_dir / "eval.json").is_file():
        raise FileNotFoundError(f"{run_dir} has no eval.json: only a finished run can be shipped")
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
        # A path would land outside the package's list of shipped policies.
        raise ValueError(f"name must be a plain folder name such as formation_N4, got {name!r}")
    if not (run_dir / "config.json").is_file():
        raise FileNotFoundError(f"{run_dir} has no config.json: its policy could not be rebuilt")
    report = json.loads((run_dir / "eval.json").read_text())
    folder = PRETRAINED_DIR / name
    if folder.exists() and not force:
        raise FileExistsError(f"{folder} exists (a shipped policy); --force replaces it")
    # Built beside it and moved into place whole: a failure (non-finite weights, say) leaves
    # the shipped folder as it was, and a replaced one keeps no file of the old.
    partial = folder.with_name(folder.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    try:
        save_policy(run_dir / "checkpoints" / "best.pt", partial / "checkpoints" / "best.pt")
        # Machine paths (the run's --out) are not shipped.
        (partial / "config.json").write_text(relative((run_dir / "config.json").read_text()))
        (partial / "eval.json").write_text(relative(json.dumps(report, indent=2) + "\n"))
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    if folder.exists():
        shutil.rmtree(folder)
    partial.rename(folder)
    return folder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("name")
    parser.add_argument("--force", action="store_true", help="replace an existing <name>")
    args = parser.parse_args()
    try:
        folder = export(args.run_dir, args.name, force=args.force)
    except (FileExistsError, FileNotFoundError, ValueError) as error:
        parser.error(str(error))
    print(f"wrote {folder}")


if __name__ == "__main__":
    main()
