#!/usr/bin/env python3
"""The code's structure, measured from the source text: import cycles between files and the
files that are too long before their tests.

    scripts/structure.py            # prints both; exits 1 if there is a cycle or a long file
    scripts/structure.py --report   # prints both, always exits 0

Import cycles: for every crate of the workspace (each library and binary root, the modules
they declare with `mod name;`), a file imports another when its code outside `#[cfg(test)]`
names a path into it (`use crate::a::b::X`, `super::X`, `crate::a::b::f(..)`, grouped
`use` trees included). A parent's `pub use child::X` (a module's face re-exporting its own
children) is not counted. A cycle is a strongly connected set of two or more files.

Long files: a file's lines before its first `#[cfg(test)]` that starts its test module
(or all of them) may be at most LIMIT, unless one of its first 20 lines says why it is one
file (the words "one file").
"""

import os
import re
import sys
from collections import defaultdict

LIMIT = 650
CRATE_ROOTS = [
    "common/src/lib.rs",
    "robot/src/lib.rs",
    "robot/src/main.rs",
    "operator/src/lib.rs",
    "operator/src/main.rs",
    "tests/src/lib.rs",
]


def strip(text):
    """The text without comments, string and char literals (replaced by spaces, lines kept)."""
    out = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif text.startswith("/*", i):
            depth, i = 1, i + 2
            while i < n and depth:
                if text.startswith("/*", i):
                    depth, i = depth + 1, i + 2
                elif text.startswith("*/", i):
                    depth, i = depth - 1, i + 2
                else:
                    if text[i] == "\n":
                        out.append("\n")
                    i += 1
        elif c == "r" and re.match(r'r#*"', text[i:i + 10]) and (i == 0 or not (text[i - 1].isalnum() or text[i - 1] == "_")):
            m = re.match(r'r(#*)"', text[i:])
            end = text.find('"' + m.group(1), i + len(m.group(0)))
            end = n if end < 0 else end + 1 + len(m.group(1))
            out.append('""' + "\n" * text.count("\n", i, end))
            i = end
        elif c == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            out.append('""' + "\n" * text.count("\n", i, j))
            i = j + 1
        elif c == "'":
            m = re.match(r"'(\\.[^']*|[^\\'])'", text[i:])
            if m:
                out.append("' '")
                i += len(m.group(0))
            else:
                out.append(c)
                i += 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


def skip_block(s, i):
    """From position i, skips to the end of the next item: its `;` or its braced body."""
    depth = 0
    while i < len(s):
        c = s[i]
        if c in "([":
            depth += 1
        elif c in ")]":
            depth -= 1
        elif c == ";" and depth == 0:
            return i + 1
        elif c == "{" and depth == 0:
            d = 1
            i += 1
            while i < len(s) and d:
                if s[i] == "{":
                    d += 1
                elif s[i] == "}":
                    d -= 1
                i += 1
            return i
        i += 1
    return i


def without_tests(s):
    """The stripped text with every `#[cfg(test)]` item removed."""
    out, i = [], 0
    pat = re.compile(r"#\[cfg\(test\)\]")
    while True:
        m = pat.search(s, i)
        if not m:
            out.append(s[i:])
            return "".join(out)
        out.append(s[i:m.start()])
        i = skip_block(s, m.end())


def expand_use(tree, prefix=""):
    """The paths of a `use` tree (`a::{b, c::{d, e}}` → a::b, a::c::d, a::c::e)."""
    tree = tree.strip()
    m = re.match(r"^(.*?)::\{(.*)\}$", tree, re.S)
    if m:
        head = prefix + m.group(1).strip() + "::"
        parts, depth, cur = [], 0, ""
        for ch in m.group(2):
            if ch == "{":
                depth += 1
            elif ch == "}":
                depth -= 1
            if ch == "," and depth == 0:
                parts.append(cur)
                cur = ""
            else:
                cur += ch
        parts.append(cur)
        paths = []
        for p in parts:
            if p.strip():
                paths += expand_use(p, head)
        return paths
    if tree.startswith("{") and tree.endswith("}"):
        return expand_use("x::" + tree, prefix)[0:0] or [
            q for p in tree[1:-1].split(",") if p.strip() for q in expand_use(p, prefix)]
    return [prefix + re.split(r"\s+as\s+", tree)[0].strip()]


class Crate:
    def __init__(self, root):
        self.root = root
        self.files = {}  # module path (tuple) -> file
        self.paths = {}  # file -> module path
        self.walk(root, ())

    def walk(self, path, mod):
        self.files[mod] = path
        self.paths[path] = mod
        code = without_tests(strip(open(path, encoding="utf-8").read()))
        base = os.path.dirname(path)
        name = os.path.basename(path)
        if name not in ("lib.rs", "main.rs", "mod.rs"):
            base = os.path.join(base, name[:-3])
        for m in re.finditer(r"(?:pub(?:\([^)]*\))?\s+)?mod\s+(\w+)\s*;", code):
            child = m.group(1)
            for cand in (os.path.join(base, child + ".rs"), os.path.join(base, child, "mod.rs")):
                if os.path.exists(cand):
                    self.walk(cand, mod + (child,))
                    break

    def resolve(self, mod, path):
        """The file a path written in module `mod` points into, or None."""
        segs = [p for p in path.split("::") if p]
        if not segs:
            return None
        if segs[0] == "crate":
            cur, segs = (), segs[1:]
        elif segs[0] in ("super", "self"):
            cur = mod
            while segs and segs[0] in ("super", "self"):
                if segs[0] == "super":
                    cur = cur[:-1]
                segs = segs[1:]
        else:
            return None
        for s in segs:
            if cur + (s,) in self.files:
                cur = cur + (s,)
            else:
                break
        return self.files.get(cur)

    def edges(self):
        out = defaultdict(set)
        for path, mod in self.paths.items():
            code = without_tests(strip(open(path, encoding="utf-8").read()))
            found = []
            for m in re.finditer(r"\b(pub(?:\([^)]*\))?\s+)?use\s+([^;]+);", code):
                reexport = bool(m.group(1))
                for p in expand_use(m.group(2)):
                    found.append((p, reexport))
            body = re.sub(r"\buse\s+[^;]+;", " ", code)
            for m in re.finditer(r"\b(?:crate|super|self)(?:::\w+)+", body):
                found.append((m.group(0), False))
            for p, reexport in found:
                target = self.resolve(mod, p)
                if target is None or target == path:
                    continue
                tmod = self.paths[target]
                if reexport and tmod[:len(mod)] == mod:
                    continue  # a module's face re-exporting its own children
                out[path].add(target)
        return out


def cycles(edges):
    """Strongly connected components of two or more files (Tarjan)."""
    index, low, stack, on, comps, counter = {}, {}, [], set(), [], [0]
    nodes = set(edges) | {t for ts in edges.values() for t in ts}

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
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
                comps.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return comps


def lines_before_tests(path):
    lines = open(path, encoding="utf-8").read().split("\n")
    for k, line in enumerate(lines):
        if line.strip() == "#[cfg(test)]" and k + 1 < len(lines) and re.match(r"\s*(pub(\(\w+\))?\s+)?mod\s+\w+", lines[k + 1]):
            return k, lines
    return len(lines), lines


def main():
    report_only = "--report" in sys.argv
    os.chdir(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
    all_cycles, files = [], set()
    for root in CRATE_ROOTS:
        if not os.path.exists(root):
            continue
        c = Crate(root)
        files |= set(c.paths)
        for comp in cycles(c.edges()):
            if comp not in all_cycles:
                all_cycles.append(comp)
    print(f"import cycles: {len(all_cycles)}")
    for comp in all_cycles:
        print("  " + " <-> ".join(comp))
    long_files = []
    sizes = []
    for path in sorted(files):
        n, lines = lines_before_tests(path)
        sizes.append((n, path))
        said = any("one file" in line.lower() for line in lines[:20])
        if n > LIMIT and not said:
            long_files.append((n, path))
    sizes.sort(reverse=True)
    print(f"largest files before their tests: " + ", ".join(f"{p} {n}" for n, p in sizes[:8]))
    print(f"files over {LIMIT} lines before their tests without a reason: {len(long_files)}")
    for n, p in long_files:
        print(f"  {p} {n}")
    if (all_cycles or long_files) and not report_only:
        sys.exit(1)


if __name__ == "__main__":
    main()
