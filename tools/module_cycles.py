#!/usr/bin/env python3
"""Import cycles between the modules of the engine and the app.

Each source file is a module (`a/mod.rs` is `a`, `a/b.rs` is `a::b`). A module depends on
another when its code (comments and `#[cfg(test)]` blocks left out) names it by a path
(`crate::a::b::Item`, `super::b::Item`), resolved to the longest module the path reaches.
Dependencies between a module and its own ancestors are not counted (a parent declares its
children and re-exports them; a child uses its parent's items): a cycle is a loop through
modules that are not nested in each other. Prints every cycle and exits 1 when there is one.

Usage: tools/module_cycles.py [crate source dirs...]   (default: engine/src app/src)
"""
import os
import re
import sys


def module_of(root, path):
    rel = os.path.relpath(path, root)[: -len(".rs")].split(os.sep)
    if rel[-1] == "mod":
        rel = rel[:-1]
    if rel in (["lib"], ["main"]):
        return ()
    return tuple(rel)


def code_of(text):
    """The file's code without comments and without its `#[cfg(test)]` items."""
    text = re.sub(r"//[^\n]*", "", text)
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    out, i = [], 0
    for m in re.finditer(r"#\[cfg\(test\)\]", text):
        if m.start() < i:
            continue
        out.append(text[i : m.start()])
        # Skip the item: to the end of its first balanced `{ ... }` or its `;`.
        j, depth = m.end(), 0
        while j < len(text):
            c = text[j]
            if c == "{":
                depth += 1
            elif c == "}":
                depth -= 1
                if depth == 0:
                    j += 1
                    break
            elif c == ";" and depth == 0:
                j += 1
                break
            j += 1
        i = j
    out.append(text[i:])
    return "".join(out)


def expand_use_trees(code):
    """`crate::{a::X, b::{c, d}}` written out as `crate::a::X crate::b::c crate::b::d`."""

    def expand(prefix, body):
        items, depth, start = [], 0, 0
        for i, c in enumerate(body):
            if c == "{":
                depth += 1
            elif c == "}":
                depth -= 1
            elif c == "," and depth == 0:
                items.append(body[start:i])
                start = i + 1
        items.append(body[start:])
        out = []
        for item in items:
            item = item.strip()
            if not item:
                continue
            if "{" in item:
                head, _, inner = item.partition("{")
                head = head.strip().rstrip(":").strip()
                out += expand(prefix + "::" + head if head else prefix, inner[: inner.rindex("}")])
            else:
                out.append(prefix + "::" + item.split(" as ")[0].strip())
        return out

    paths = []
    for m in re.finditer(r"\b((?:crate|super)(?:::super)*(?:::[a-z_][a-z0-9_]*)*)::\{", code):
        depth, j = 1, m.end()
        while j < len(code) and depth:
            depth += {"{": 1, "}": -1}.get(code[j], 0)
            j += 1
        paths += expand(m.group(1), code[m.end() : j - 1])
    return " ".join(paths)


def is_nested(a, b):
    n = min(len(a), len(b))
    return a[:n] == b[:n]


def cycles(root):
    files = {}
    for d, _, names in os.walk(root):
        for name in names:
            if name.endswith(".rs"):
                path = os.path.join(d, name)
                files[module_of(root, path)] = code_of(open(path, encoding="utf-8").read())
    modules = set(files)
    edges = {m: set() for m in modules}
    for m, code in files.items():
        code = code + " " + expand_use_trees(code)
        for path in re.findall(r"\b((?:crate|super)(?:::[a-z_][a-z0-9_]*)+)", code):
            parts = path.split("::")
            if parts[0] == "crate":
                base, rest = (), parts[1:]
            else:
                base = m
                while parts and parts[0] == "super":
                    base, parts = base[:-1], parts[1:]
                rest = parts
            target = base
            for p in rest:
                if target + (p,) in modules:
                    target = target + (p,)
                else:
                    break
            if target != m and not is_nested(m, target):
                edges[m].add(target)
    # Tarjan's strongly connected components.
    index, low, stack, on, found = {}, {}, [], set(), []
    counter = [0]
    sys.setrecursionlimit(100000)

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(modules):
        if v not in index:
            visit(v)
    return found, edges


def main():
    roots = sys.argv[1:] or ["engine/src", "app/src"]
    bad = False
    for root in roots:
        found, edges = cycles(root)
        for comp in found:
            bad = True
            names = ["::".join(m) or "crate" for m in comp]
            print(f"{root}: import cycle between {', '.join(names)}")
            for a in comp:
                for b in sorted(edges[a]):
                    if b in comp:
                        print(f"  {'::'.join(a)} -> {'::'.join(b)}")
    if not bad:
        print("no import cycles in " + ", ".join(roots))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
