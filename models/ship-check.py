#!/usr/bin/env python3
"""Does a trained run pass the shipping rule of docs/training.md ("Shipping a model")?

    python3 models/ship-check.py CANDIDATE_DIR SHIPPED_DIR [--network vopydnet]
        [--edge-sets test3,test4] [--sets test3,test4,test,test2]

CANDIDATE_DIR holds the run's `eval-SET.json` (as models/train-round4.sh
writes them); SHIPPED_DIR holds the shipped model's `NETWORK-SET.json` and
the points' `points-SET.json` (`vopyd eval --json`, each on the same set,
`--points vo_mono`). Prints one row a set and each rule's verdict; exits 0
when every rule holds, 1 when one fails, 2 when a file is missing or bad.

The rule, as issue 28 states it:
- edge F1 rises on each of the edge sets (world 2's held-out sets);
- no Eigen metric is worse than the shipped model's on any set;
- abs rel and RMSE beat the points alone on every set (VO variants).
That the VO branch still follows its points (DD within 10% of SD at the
points) is not in the eval files: tests/models.rs checks it on the model in
models/, so run `cargo test --test models` after copying a candidate there.
"""
import argparse
import json
import sys

# Lower is better for these, higher for the deltas.
LOWER = ("abs_rel", "sq_rel", "rmse", "rmse_log")
HIGHER = ("a1", "a2", "a3")


def load(path):
    try:
        with open(path) as f:
            report = json.load(f)
        return report["metrics"], report["boundary"]
    except (OSError, ValueError, KeyError) as e:
        print(f"ship-check: {path}: {e!r} (write it with `vopyd eval --json`)", file=sys.stderr)
        sys.exit(2)


def worse(metric, candidate, shipped):
    return candidate > shipped if metric in LOWER else candidate < shipped


def check(candidate_dir, shipped_dir, network, sets, edge_sets, vo):
    failures = []
    print("| set | metric | candidate | shipped | points |")
    print("|---|---|---|---|---|")
    for s in sets:
        cand, cand_edges = load(f"{candidate_dir}/eval-{s}.json")
        ship, ship_edges = load(f"{shipped_dir}/{network}-{s}.json")
        points = load(f"{shipped_dir}/points-{s}.json")[0] if vo else None
        for m in LOWER + HIGHER:
            mark = ""
            if worse(m, cand[m], ship[m]):
                failures.append(f"{s}: {m} {cand[m]:.4f} is worse than the shipped {ship[m]:.4f}")
                mark = " ✗"
            p = f"{points[m]:.4f}" if points else ""
            print(f"| {s} | {m} | {cand[m]:.4f}{mark} | {ship[m]:.4f} | {p} |")
        f1, shipped_f1 = cand_edges["f1"], ship_edges["f1"]
        rises = f1 > shipped_f1
        if s in edge_sets and not rises:
            failures.append(f"{s}: edge F1 {f1:.4f} does not rise over the shipped {shipped_f1:.4f}")
        print(f"| {s} | edge F1 | {f1:.4f}{'' if rises or s not in edge_sets else ' ✗'} | {shipped_f1:.4f} | |")
        if points:
            for m in ("abs_rel", "rmse"):
                if cand[m] >= points[m]:
                    failures.append(f"{s}: {m} {cand[m]:.4f} does not beat the points alone ({points[m]:.4f})")
    return failures


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("candidate")
    ap.add_argument("shipped")
    ap.add_argument("--network", default="vopydnet", choices=["vopydnet", "pydnet"])
    ap.add_argument("--sets", default="test3,test4,test,test2")
    ap.add_argument("--edge-sets", default="test3,test4")
    args = ap.parse_args()
    sets = args.sets.split(",")
    edge_sets = args.edge_sets.split(",")
    unknown = [s for s in edge_sets if s not in sets]
    if unknown:
        print(f"ship-check: --edge-sets {','.join(unknown)} not among --sets {args.sets}", file=sys.stderr)
        return 2
    failures = check(args.candidate, args.shipped, args.network, sets, edge_sets, args.network == "vopydnet")
    if failures:
        print("\ndoes not ship:")
        for f in failures:
            print(f"- {f}")
        return 1
    print("\nships: every rule in the eval files holds (now check that it follows its points: "
          "copy it into models/ and run `cargo test --test models`)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
