#!/usr/bin/env python3
"""Compares two study outputs (rows.csv of `ivnn reproduce` or examples/study_convergence
--out): per (sigma, criterion) and metric, the difference of the means against the spread
std/sqrt(n) of the first (both std/sqrt(n) printed), flagging the rows where it is larger.

    python3 scripts/study-diff.py /tmp/grid-before/rows.csv /tmp/grid-after/rows.csv
"""
import csv
import math
import sys
from collections import defaultdict

METRICS = ["w0_31", "parameter_distance", "test_residual_norm", "tracking_error_norm", "iterations"]


def load(path):
    groups = defaultdict(lambda: defaultdict(list))
    for r in csv.DictReader(open(path)):
        for m in METRICS:
            if r[m]:
                groups[(float(r["sigma"]), r["criterion"])][m].append(float(r[m]))
    return groups


def stats(v):
    n = len(v)
    mean = sum(v) / n
    std = math.sqrt(sum((x - mean) ** 2 for x in v) / (n - 1)) if n > 1 else 0.0
    return n, mean, std


def main(before, after):
    a, b = load(before), load(after)
    outside = 0
    print("sigma criterion metric | mean before, after | diff | sem before, after | diff/sem")
    for key in sorted(a):
        for m in METRICS:
            if m == "iterations" or m not in b[key]:
                continue
            (n, ma, sa), (nb, mb, sb) = stats(a[key][m]), stats(b[key][m])
            sem, semb = sa / math.sqrt(n), sb / math.sqrt(nb)
            d = mb - ma
            ratio = abs(d) / sem if sem > 0 else (0.0 if d == 0 else math.inf)
            flag = "  OUTSIDE" if ratio > 1 else ""
            outside += ratio > 1
            print(f"{key[0]:<6} {key[1]:3} {m:20} | {ma:.5e} {mb:.5e} | {d:+.2e} | {sem:.1e} {semb:.1e} | {ratio:.2f}{flag}")
        ia, ib = a[key]["iterations"], b[key]["iterations"]
        print(f"{key[0]:<6} {key[1]:3} iterations mean {sum(ia)/len(ia):.1f} -> {sum(ib)/len(ib):.1f}")
    print(f"{outside} (sigma, criterion, metric) cells outside std/sqrt(n)")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
