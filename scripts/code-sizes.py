#!/usr/bin/env python3
"""Sizes of lernr's code: the largest files under src/ and the longest functions (lines from `fn` to its closing
brace, tests included), for the rule of thumb in docs/architecture.md (files ≲ 600 lines, functions ≲ 100).

`python3 scripts/code-sizes.py [N]` prints the N largest of each (default 10)."""
import os, re, sys

n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
files, fns = [], []
for dp, _, names in os.walk("src"):
    for name in names:
        if not name.endswith(".rs"):
            continue
        path = os.path.join(dp, name)
        lines = open(path, encoding="utf-8").read().split("\n")
        files.append((len(lines), path))
        for i, line in enumerate(lines):
            m = re.match(r"^(\s*)(pub(\([^)]*\))? )?(const )?(unsafe )?fn ([a-z_0-9]+)", line)
            if not m or line.rstrip().endswith(";"):
                continue
            indent = m.group(1)
            for j in range(i + 1, len(lines)):
                if lines[j] == indent + "}":
                    fns.append((j - i + 1, f"{path}:{i + 1} {m.group(6)}"))
                    break
files.sort(reverse=True)
fns.sort(reverse=True)
print("largest files:")
for k, p in files[:n]:
    print(f"  {k:5} {p}")
print("longest functions:")
for k, p in fns[:n]:
    print(f"  {k:5} {p}")
print(f"{sum(1 for k, _ in files if k > 600)} files over 600 lines, {sum(1 for k, _ in fns if k > 100)} functions over 100")
