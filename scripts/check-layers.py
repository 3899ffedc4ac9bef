#!/usr/bin/env python3
"""Checks lernr's layering: every file under src/ imports only from its own layer folder or from layers below it,
and no two folders import each other (directly or through others).

The layers, bottom to top (the same list as the crate docs in src/lib.rs and docs/architecture.md):

    core -> kernels -> models -> vl -> {map, sim} -> {planning, query} -> tasks -> serve -> cli

Folders on one line in braces share a layer and may not import each other. An import is any path through
`crate::` (or `lernr::` in the binary's `cli/`), `super::` or `self::` outside comments, in a `use` or inline.
A folder may always name its own sub-folders (it declares them); any other ring between folders is an error.

Limits: `//` comments and one-line string literals are skipped; `/* */` comments, multi-line strings and
paths written inside strings (e.g. serde attributes) are not understood, and `super::` inside an inline `mod`
block is resolved from the file, not the block.

Run from the repository root: `python3 scripts/check-layers.py` (CI runs it). Exits 1 naming each file, line and
import that breaks the rule.
"""

import os
import re
import sys
from collections import defaultdict

LAYERS = [["core"], ["kernels"], ["models"], ["vl"], ["map", "sim"], ["planning", "query"], ["tasks"], ["serve"], ["cli"]]
RANK = {name: rank for rank, names in enumerate(LAYERS) for name in names}
ROOT_FILES = {"lib.rs", "main.rs"}  # the crate roots declare the layers and re-export the public API

# A path head and its segments; a `::{` after them opens a group whose end is found by counting braces.
PATH = re.compile(r"\b(crate|lernr|super|self)((?:::[A-Za-z_][A-Za-z0-9_]*)*)(::\{)?")


def module_of(path):
    """`src/models/rnr/encoder.rs` -> ['models', 'rnr', 'encoder']; `src/map/mod.rs` -> ['map']."""
    parts = os.path.relpath(path, "src")[:-3].split(os.sep)
    if parts[-1] == "mod":
        parts = parts[:-1]
    return parts


def strip_comments(text):
    """Drops `//` comments (doc comments included) and string literals, keeping line numbers."""
    out = []
    for line in text.split("\n"):
        line = re.sub(r'"(?:[^"\\]|\\.)*"', '""', line)
        i = line.find("//")
        out.append(line if i < 0 else line[:i])
    return "\n".join(out)


def group_at(text, start):
    """The `{...}` group opening at `text[start] == '{'`, braces inside counted."""
    depth = 0
    for i in range(start, len(text)):
        if text[i] == "{":
            depth += 1
        elif text[i] == "}":
            depth -= 1
            if depth == 0:
                return text[start : i + 1]
    return text[start:]


def expand(group):
    """`{a, b::{c, d}, e::f}` -> ['a', 'b::c', 'b::d', 'e::f']: every path the group names."""
    inner = group[1:-1]
    items, depth, cur = [], 0, ""
    for ch in inner:
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        if ch == "," and depth == 0:
            items.append(cur.strip())
            cur = ""
        else:
            cur += ch
    items.append(cur.strip())
    out = []
    for item in items:
        item = item.split(" as ")[0].strip()
        if not item or item == "self" or item == "*":
            continue
        if "{" in item:
            head, rest = item.split("{", 1)
            head = head.rstrip(":").strip()
            for sub in expand("{" + rest):
                out.append(head + "::" + sub if head else sub)
        else:
            out.append(item.replace(" ", ""))
    return out


def targets(module, head, tail, group, in_cli):
    """Absolute module paths (lists of segments under the library crate) that one path names."""
    segs = [s for s in tail.split("::") if s]
    if head == "crate":
        base = ["cli"] if in_cli else []
    elif head == "lernr":
        base = []
    elif head == "self":
        base = list(module)
    else:  # super (possibly repeated)
        base = list(module[:-1])
        while segs and segs[0] == "super":
            base = base[:-1]
            segs = segs[1:]
    full = base + segs
    if group:
        return [full + [s for s in g.split("::") if s] for g in expand(group)] or [full]
    return [full]


def main():
    errors = []
    folder_edges = defaultdict(dict)  # folder -> {folder: (file, line, text)}
    files = []
    for dirpath, _, names in os.walk("src"):
        for name in names:
            if name.endswith(".rs"):
                files.append(os.path.join(dirpath, name))
    for path in sorted(files):
        rel = os.path.relpath(path, "src")
        if rel in ROOT_FILES:
            continue
        module = module_of(path)
        layer = module[0]
        if layer not in RANK:
            errors.append(f"{path}: top-level module '{layer}' is in no layer (add it to LAYERS in {sys.argv[0]})")
            continue
        in_cli = layer == "cli"
        folder = os.path.dirname(rel)
        text = strip_comments(open(path, encoding="utf-8").read())
        for m in PATH.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            group = group_at(text, m.end() - 1) if m.group(3) else None
            for target in targets(module, m.group(1), m.group(2), group, in_cli):
                if not target:
                    continue
                top = target[0]
                if top not in RANK:
                    continue  # an item at the crate root (Error, Result) or a std path
                shown = ("lernr::" if in_cli and m.group(1) == "lernr" else "crate::") + "::".join(target)
                if top != layer:
                    ok = RANK[top] < RANK[layer]
                    if not ok:
                        why = "the same layer" if RANK[top] == RANK[layer] else "a layer above"
                        errors.append(
                            f"{path}:{line}: imports `{shown}` ('{top}', {why}) from layer '{layer}' "
                            f"(allowed: {', '.join(n for n in RANK if RANK[n] < RANK[layer]) or 'nothing'})"
                        )
                # the folder the target lives in, for the ring check
                tpath = os.path.join("src", *target)
                while target and not (os.path.isdir(tpath) or os.path.isfile(tpath + ".rs")):
                    target = target[:-1]
                    tpath = os.path.join("src", *target)
                if not target:
                    continue
                tfolder = os.sep.join(target) if os.path.isdir(tpath) else os.sep.join(target[:-1])
                if tfolder != folder and not tfolder.startswith(folder + os.sep) and tfolder:
                    folder_edges[folder].setdefault(tfolder, (path, line, shown))
    # rings between folders
    seen, stack, on_stack = set(), [], set()

    def visit(node):
        seen.add(node)
        stack.append(node)
        on_stack.add(node)
        for nxt in folder_edges.get(node, {}):
            if nxt in on_stack:
                ring = stack[stack.index(nxt):] + [nxt]
                steps = []
                for a, b in zip(ring, ring[1:]):
                    f, ln, shown = folder_edges[a][b]
                    steps.append(f"{a}/ -> {b}/ ({f}:{ln} `{shown}`)")
                errors.append("import ring between folders: " + "; ".join(steps))
            elif nxt not in seen:
                visit(nxt)
        stack.pop()
        on_stack.discard(node)

    for node in sorted(folder_edges):
        if node not in seen:
            visit(node)
    if errors:
        for e in errors:
            print(e)
        print(f"\n{len(errors)} layering error(s); the layers are: " + " -> ".join("/".join(n) for n in LAYERS))
        return 1
    print(f"layers ok: {len(files)} files, " + " -> ".join("{" + ", ".join(n) + "}" if len(n) > 1 else n[0] for n in LAYERS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
