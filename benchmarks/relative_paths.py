"""Rewrite machine-absolute run paths in committed results as paths relative to the repository.

Older records name their run directories as the machine that trained them saw them
(``/some/checkout/runs/...``); ``compare.py`` now records ``runs/...``. This rewrites every
absolute path ending in a ``runs/`` folder, in the text files under ``benchmarks/results/``
(JSON, JSON lines, Markdown, CSV), to the part from ``runs/`` on.

    python benchmarks/relative_paths.py [--check]
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from torchrl_cdc.training.checkpoint import save_text

RESULTS = Path(__file__).resolve().parent / "results"
# Not inside a URL (https://host/.../runs/x) or a relative path: only a path starting at "/".
ABSOLUTE_RUN_PATH = re.compile(r"(?<![\w.~:/-])/(?:[\w.-]+/)+?(?=runs/)")
SUFFIXES = {".json", ".jsonl", ".md", ".csv"}


def relative(text: str) -> str:
    return ABSOLUTE_RUN_PATH.sub("", text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--check",
        action="store_true",
        help="change nothing; exit with status 1 if a file would change",
    )
    args = parser.parse_args()
    changed = []
    for path in sorted(RESULTS.rglob("*")):
        if path.suffix not in SUFFIXES or not path.is_file():
            continue
        text = path.read_text()
        new = relative(text)
        if new != text:
            changed.append(path)
            if not args.check:
                save_text(path, new)
    verb = "would rewrite" if args.check else "rewrote"
    print(f"{verb} {len(changed)} files")
    for path in changed:
        print(f"  {path.relative_to(RESULTS.parent.parent)}")
    if args.check and changed:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
