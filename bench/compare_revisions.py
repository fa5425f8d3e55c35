"""compare_revisions: the whole-arm tick ((f) of bench_perf) of a git revision against the work tree,
side by side in one run: the two alternate (A B A B ...), each in a fresh process on the same
recorded inputs of its own code, so that the machine's drift hits both alike.

    python bench/compare_revisions.py REV [--against REV2] [--rounds N] [--whole-arm-s S]
                                          [--occluded-from-s S]

REV (and REV2, if given, instead of the work tree) is checked out into a temporary git worktree
(removed afterwards) and its compiled kernels are built there; the harness (bench_perf) is the
work tree's for both. Prints p50 / p99 of the tick within d_max (with --occluded-from-s: of the
ticks in conservative mode, the person's tracks stale) per round, DAQP and OSQP, and their ratios work tree / REV.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# the work tree's harness (bench_perf) for both, each on its own tree's package: imported from the
# tree first (bench_perf puts the work tree on sys.path; the package's submodules follow its __path__)
PROBE = ("import json, sys; sys.path.insert(0, {tree!r}); import energy_safety_controller as e; "
         "assert e.__file__.startswith({tree!r}), e.__file__; sys.path.insert(0, {bench!r}); import bench_perf as b; "
         "assert b.ctl.__file__.startswith({tree!r}), b.ctl.__file__; "
         "r = b.whole_arm({seconds}, occluded_from_s={occluded}); print('RESULT ' + json.dumps(r))")


def one_run(tree: Path, seconds: float, occluded_from_s: float | None = None) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    probe = PROBE.format(tree=str(tree), bench=str(ROOT / "bench"), seconds=seconds, occluded=occluded_from_s)
    out = subprocess.run([sys.executable, "-c", probe], cwd=tree, env=env, capture_output=True, text=True)
    line = next((x for x in out.stdout.splitlines() if x.startswith("RESULT ")), None)
    if out.returncode != 0 or line is None:
        raise RuntimeError(f"bench in {tree} failed: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(line[len("RESULT "):])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="compare_revisions", description=__doc__.splitlines()[0])
    ap.add_argument("rev", help="git revision to compare the work tree against (e.g. HEAD~3)")
    ap.add_argument("--against", metavar="REV2", help="a second revision in place of the work tree")
    ap.add_argument("--rounds", type=int, default=3, help="A/B rounds (default 3)")
    ap.add_argument("--whole-arm-s", type=float, default=10.0, help="simulated seconds of human_reaches_in (default 10)")
    ap.add_argument("--occluded-from-s", type=float, metavar="S",
                    help="the person's keypoints published as NaN from S on (stale tracks): the ticks in "
                         "conservative mode are compared instead of those within d_max")
    a = ap.parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))   # the worktree is removed on SIGTERM too
    if a.rounds < 1 or a.whole_arm_s <= 0:
        ap.error("--rounds must be ≥ 1 and --whole-arm-s > 0")
    if a.occluded_from_s is not None and not 0.0 <= a.occluded_from_s < a.whole_arm_s:
        ap.error(f"--occluded-from-s must be in [0, --whole-arm-s), got {a.occluded_from_s:g}")
    ticks = "within_d_max" if a.occluded_from_s is None else "conservative"
    sha = subprocess.run(["git", "rev-parse", "--short", a.rev], cwd=ROOT, capture_output=True, text=True)
    if sha.returncode != 0:
        ap.error(f"unknown revision '{a.rev}'")
    if a.against and subprocess.run(["git", "rev-parse", "--verify", "--quiet", a.against], cwd=ROOT,
                                    capture_output=True).returncode != 0:
        ap.error(f"unknown revision '{a.against}'")
    names = [a.rev] + ([a.against] if a.against else [])
    with tempfile.TemporaryDirectory(prefix="compare_rev_") as tmp:
        trees = []
        try:
            for i, rev in enumerate(names):
                tree = Path(tmp) / f"rev{i}"
                subprocess.run(["git", "worktree", "add", "--detach", str(tree), rev], cwd=ROOT, check=True,
                               capture_output=True)
                trees.append(tree)
                # the revision's compiled kernels, built in its tree against this venv (about 70 s)
                print(f"[compare_revisions] building {rev}'s compiled kernels", file=sys.stderr, flush=True)
                built = subprocess.run([sys.executable, "setup.py", "build_ext", "--inplace"], cwd=tree,
                                       capture_output=True, text=True)
                if built.returncode != 0:
                    raise RuntimeError(f"building {rev}'s extensions failed: {built.stderr.strip().splitlines()[-1:]}")
            B = trees[1] if a.against else ROOT
            res = {"rev": [], "work tree": []}
            for k in range(a.rounds):
                for name, where in (("rev", trees[0]), ("work tree", B)):
                    print(f"[compare_revisions] round {k + 1}/{a.rounds}: {name}", file=sys.stderr, flush=True)
                    res[name].append(one_run(where, a.whole_arm_s, a.occluded_from_s))
        finally:
            for tree in trees:
                subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, capture_output=True)
    b_name = a.against or "the work tree"
    which = "within d_max" if ticks == "within_d_max" else f"in conservative mode (the person occluded from {a.occluded_from_s:g} s)"
    print(f"whole-arm tick {which} [µs], {sha.stdout.strip()} (A) against {b_name} (B), "
          f"{a.rounds} alternating rounds of {a.whole_arm_s:g} s")
    print("| backend | round | A p50 | A p99 | B p50 | B p99 | B/A p99 |")
    print("|---|---|---|---|---|---|---|")
    for backend in ("daqp", "osqp"):
        ratios = []
        for k, (ra, rb) in enumerate(zip(res["rev"], res["work tree"])):
            A, B = ra[backend][ticks]["tick_us"], rb[backend][ticks]["tick_us"]
            if not (A["n"] and B["n"]):
                print(f"| {backend} | {k + 1} | no such ticks: {A['n']} in A, {B['n']} in B | | | | |")
                continue
            ratios.append(B["p99"] / A["p99"])
            print(f"| {backend} | {k + 1} | {A['p50']:.0f} | {A['p99']:.0f} | {B['p50']:.0f} | "
                  f"{B['p99']:.0f} | {ratios[-1]:.3f} |")
        if not ratios:
            continue
        print(f"| {backend} | median ratio | | | | | {float(np.median(ratios)):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
