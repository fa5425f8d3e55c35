"""make bench-setup: the README's set-up times, measured in a fresh clone, install included.

`.ci/run` (the README's `make test`) or `make demo` in a fresh clone of a committed revision,
optionally with a CPU hog on one core (`python -c "while True: pass"`, ended by its PID) →
bench/results.json ("setup_timing", every run kept), then the README's set-up block from it."""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CLEAN_ENV = dict(os.environ)   # before bench_ros sets its ROS defaults: the clone runs as CI would

from bench_ros import ROOT, log, machine  # noqa: E402

RESULTS = ROOT / "bench" / "results.json"
COMMANDS = {"test": [".ci/run"], "demo": ["make", "demo"]}
PROGRESS_S = 60.0        # a progress line this often
CI_LIMIT_S = 20 * 60     # the guide's budget for .ci/run


def _last_line(path: Path) -> str:
    try:
        lines = [x for x in path.read_text(errors="replace").splitlines() if x.strip()]
    except OSError:
        return ""
    return lines[-1][-100:] if lines else ""


def timed_run(what: str, rev: str, hog: bool, keep: bool = False) -> dict:
    """Clone `rev` of this repository into a fresh directory and run COMMANDS[what] there."""
    commit = subprocess.run(["git", "rev-parse", "--short", rev], cwd=ROOT, check=True, capture_output=True,
                            text=True).stdout.strip()
    work = Path(tempfile.mkdtemp(prefix=f"setup_{what}_"))
    clone = work / "clone"
    subprocess.run(["git", "clone", "--quiet", str(ROOT), str(clone)], check=True)
    subprocess.run(["git", "checkout", "--quiet", commit], cwd=clone, check=True)
    out = work / "output.log"
    entry = {"what": what, "hog": hog, "commit": commit, "machine": machine()}
    hog_proc = subprocess.Popen([sys.executable, "-c", "while True: pass"], env=CLEAN_ENV) if hog else None
    log(f"{what}: {' '.join(COMMANDS[what])} in {clone} (commit {commit}{', CPU hog pid %d' % hog_proc.pid if hog else ''}); "
        f"output in {out}")
    t0 = time.monotonic()
    try:
        with out.open("w") as f:
            proc = subprocess.Popen(COMMANDS[what], cwd=clone, stdout=f, stderr=subprocess.STDOUT, env=CLEAN_ENV)
            while proc.poll() is None:
                try:
                    proc.wait(timeout=PROGRESS_S)
                except subprocess.TimeoutExpired:
                    log(f"{what}: {time.monotonic() - t0:.0f} s … {_last_line(out)}")
    finally:
        if hog_proc is not None:
            hog_proc.kill()
            hog_proc.wait()
    entry["wall_s"] = time.monotonic() - t0
    entry["exit_code"] = proc.returncode
    text = out.read_text(errors="replace")
    entry["pytest_summaries"] = re.findall(r"^=*\s*(\d+ (?:passed|failed)[^\n]*?) in [\d.]+s", text, re.M)
    log(f"{what}: exit {proc.returncode} after {entry['wall_s']:.0f} s {entry['pytest_summaries']}")
    if keep or proc.returncode != 0:
        log(f"{what}: kept {work}")
        entry["kept"] = str(work)
    else:
        shutil.rmtree(work, ignore_errors=True)
    return entry


def _duration(s: float) -> str:
    m, sec = divmod(int(round(s)), 60)
    return f"{m} min {sec} s"


def _runs_text(runs: list[dict], how: str = "make bench-setup") -> str:
    """The passing runs' times, the machine and dates, and the latest run if it failed; `how`: the
    command that measures them."""
    ok = [r for r in runs if r["exit_code"] == 0]
    if not runs:
        return f"not measured yet (`{how}`)"
    parts = []
    if ok:
        times = sorted(r["wall_s"] for r in ok)
        span = _duration(times[0]) if len(times) == 1 else f"{_duration(times[0])} to {_duration(times[-1])}"
        dates = sorted({r["machine"]["date"][:10] for r in ok})
        m = ok[-1]["machine"]
        parts.append(f"{span} ({len(ok)} passing run{'s' if len(ok) > 1 else ''}, {', '.join(dates)}, "
                     f"{m['cpu']}, {m['cores']} cores; latest: {_duration(ok[-1]['wall_s'])}, commit {ok[-1]['commit']})")
    last = runs[-1]
    if last["exit_code"] != 0:
        parts.append(f"the latest run (commit {last['commit']}, {last['machine']['date']}) **failed** "
                     f"(exit {last['exit_code']})")
    return "; ".join(parts)


def readme_block(res: dict) -> str:
    runs = [r for r in res.get("setup_timing", []) if not r.get("invalid")]   # "invalid": why the run does not count
    pick = (lambda what, hog: [r for r in runs if r["what"] == what and r["hog"] == hog])
    return ("```bash\n"
            "make demo   # installs everything into .venv (idempotent `make install`), runs the paper's five "
            "scenarios, human_reaches_in and the contact scenarios; from a fresh clone, install included: "
            f"{_runs_text(pick('demo', False), 'make bench-setup WHAT=demo')}\n"
            "make test   # the test suite (what CI runs, `.ci/run`); from a fresh clone, install included: "
            f"{_runs_text(pick('test', False))}; with a CPU hog on one core: "
            f"{_runs_text(pick('test', True), 'make bench-setup HOG=1')}\n"
            "```\n\n"
            f"Measured by `make bench-setup` (bench/setup_timing.py), which times the command in a fresh clone of "
            f"the committed revision; CI's budget for `.ci/run` is {CI_LIMIT_S // 60} min.")


def write_readme(res: dict) -> None:
    sys.path.insert(0, str(ROOT))
    from energy_safety_controller.params import replace_block  # noqa: PLC0415
    readme = ROOT / "README.md"
    readme.write_text(replace_block(readme.read_text(), "setup", readme_block(res)))
    log(f"wrote the set-up block of {readme}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--what", choices=sorted(COMMANDS), default="test",
                    help="test: .ci/run (make test); demo: make demo (default: test)")
    ap.add_argument("--hog", action="store_true", help="with a CPU hog on one core for the whole run")
    ap.add_argument("--rev", default="HEAD", help="the committed revision to clone (default: HEAD)")
    ap.add_argument("--keep", action="store_true", help="keep the clone (a failed run's is always kept)")
    ap.add_argument("--readme", action="store_true", help="only write the README's set-up block from results.json")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    res = json.loads(a.out.read_text()) if a.out.exists() else {}
    if not a.readme:
        entry = timed_run(a.what, a.rev, a.hog, a.keep)
        res = json.loads(a.out.read_text()) if a.out.exists() else {}   # other benches may have written since
        res.setdefault("setup_timing", []).append(entry)
        a.out.write_text(json.dumps(res, indent=1) + "\n")
        log(f"wrote {a.out} (setup_timing: {len(res['setup_timing'])} runs)")
        if a.what == "test" and entry["wall_s"] > CI_LIMIT_S:
            log(f"{_duration(entry['wall_s'])} is over CI's {CI_LIMIT_S // 60} min")
    write_readme(res)
    return 0 if a.readme or res["setup_timing"][-1]["exit_code"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
