#!/usr/bin/env python3
"""Fails when two public types of the workspace share a name.

    scripts/check-public-names.py

Scans the tracked Rust sources of every crate (library and binary code: not `tests/`, `benches/`,
`examples/` or a module file named `tests.rs`) for `pub struct|enum|trait|type NAME` and lists every
NAME declared in more than one place. Two things called the same make a reader (and `use`) guess which
is meant; each public type gets its own name. The Python binding's wrappers keep their Python class
names through `#[pyclass(name = "...")]` and are `Py*` in Rust.
"""

import collections
import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
DECLARATION = re.compile(r"^\s*pub\s+(?:struct|enum|trait|type)\s+([A-Z][A-Za-z0-9_]*)", re.MULTILINE)


def sources():
    listed = subprocess.run(["git", "ls-files", "*.rs"], cwd=ROOT, capture_output=True, text=True, check=True)
    for line in listed.stdout.splitlines():
        parts = pathlib.PurePosixPath(line).parts
        if {"tests", "benches", "examples"} & set(parts) or parts[-1] == "tests.rs":
            continue
        yield line


def main():
    places = collections.defaultdict(list)
    for path in sources():
        text = (ROOT / path).read_text()
        for match in DECLARATION.finditer(text):
            line = text.count("\n", 0, match.start()) + 1
            places[match.group(1)].append(f"{path}:{line}")
    shared = {name: where for name, where in places.items() if len(where) > 1}
    for name, where in sorted(shared.items()):
        print(f"public type {name} is declared {len(where)} times: {', '.join(where)}", file=sys.stderr)
    if shared:
        sys.exit(f"check-public-names: {len(shared)} public type name(s) shared; give each type its own name")
    print(f"check-public-names: {sum(map(len, places.values()))} public types, every name once")


if __name__ == "__main__":
    main()
