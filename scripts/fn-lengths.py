#!/usr/bin/env python3
"""Lines per Rust function under a folder (default src/), longest first.

A function runs from its `fn` line to the closing brace at the same indentation; closures
and nested items count toward the function that holds them. Usage:
    python3 scripts/fn-lengths.py [DIR] [--top N]
"""
import re
import sys
from pathlib import Path

FN = re.compile(r"^(\s*)(pub(\([^)]*\))?\s+)?(const\s+)?(async\s+)?(unsafe\s+)?fn\s+(\w+)")


def lengths(path):
    lines = path.read_text().splitlines()
    out = []
    for i, line in enumerate(lines):
        m = FN.match(line)
        if not m:
            continue
        indent = m.group(1)
        # A declaration without a body (trait method) ends in ';' before any '{'.
        j = i
        while j < len(lines) and "{" not in lines[j] and not lines[j].rstrip().endswith(";"):
            j += 1
        if j >= len(lines) or ("{" not in lines[j]):
            continue
        if lines[j].rstrip().endswith("}") and lines[j].count("{") == lines[j].count("}"):
            out.append((j - i + 1, m.group(7), i + 1))
            continue
        k = j + 1
        while k < len(lines) and lines[k].rstrip() != indent + "}":
            k += 1
        out.append((k - i + 1, m.group(7), i + 1))
    return out


def main():
    args = sys.argv[1:]
    top = 10
    if "--top" in args:
        top = int(args[args.index("--top") + 1])
        del args[args.index("--top") : args.index("--top") + 2]
    root = Path(args[0] if args else "src")
    rows = []
    for p in sorted(root.rglob("*.rs")):
        for n, name, line in lengths(p):
            rows.append((n, f"{p}:{line}", name))
    rows.sort(reverse=True)
    for n, loc, name in rows[:top]:
        print(f"{n:5d}  {name:32s} {loc}")


if __name__ == "__main__":
    main()
