#!/usr/bin/env python3
"""Fails when the project's documents name a repository path that does not exist.

    scripts/check-doc-paths.py

Checks every `backticked` path in README.md, ARCHITECTURE.md, BENCHMARKS.md and FUZZING.md that starts with one
of the repository's top-level folders (engine/, drivers/, pipeline/, src/, ...): a map of where things
live is only useful while its paths are real. Output names (`camera/`, `report.json`) and paths outside
the repository are not checked.
"""

import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = ["README.md", "ARCHITECTURE.md", "BENCHMARKS.md", "FUZZING.md"]
TOP = {p.name for p in ROOT.iterdir() if p.is_dir() and not p.name.startswith(".") and p.name != "target"} | {".ci"}
PATH = re.compile(r"`([A-Za-z0-9_.\-]+/[A-Za-z0-9_.\-/]*)`")


def main():
    missing = []
    for doc in DOCS:
        text = (ROOT / doc).read_text()
        for match in PATH.finditer(text):
            path = match.group(1)
            if path.split("/")[0] not in TOP:
                continue
            if not (ROOT / path).exists():
                line = text.count("\n", 0, match.start()) + 1
                missing.append(f"{doc}:{line}: `{path}` does not exist")
    for m in missing:
        print(m, file=sys.stderr)
    if missing:
        sys.exit(f"check-doc-paths: {len(missing)} path(s) in the documents do not exist")
    print(f"check-doc-paths: every repository path named in {', '.join(DOCS)} exists")


if __name__ == "__main__":
    main()
