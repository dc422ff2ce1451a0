"""What a newcomer waits for: install, the main job cold and warm, the edit loop, the suite.

    python bench/newcomer.py [--skip-test] [--write-readme] [--json]

Clones this repository's committed HEAD into a temporary folder and, with a cache folder
of its own (``XDG_CACHE_HOME``: no compiled kernel, no study result, no downloaded
wheel from an earlier run), times there, one after the other:

* ``install``: ``make install`` (the virtual environment and every package);
* ``demo_cold``: ``make demo`` right after (the kernels compile, the studies run);
* ``make_demo_total``: the two together, what a first ``make demo`` costs;
* ``demo_warm``: ``.venv/bin/palpsim demo`` again (kernels and studies from the cache);
* ``check``: ``make check`` (the edit loop);
* ``test``: ``make test`` (the whole suite), with its pass/fail counts and the time of
  each of its pytest runs (the parallel tier, the real-time tier, the paired runs).

The logs of every step are kept in ``out/newcomer/``.

Prints one JSON object (``--json``: only that). ``--write-readme`` writes the figures
into README.md between ``<!-- newcomer -->`` and ``<!-- /newcomer -->`` (the only way a
figure gets there). The issue's targets (issue 30) are printed beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGETS_S = {"make_demo_total": 120.0, "demo_warm": 20.0, "check": 90.0, "test": 480.0}
"""Issue 30's limits (s) on a machine of 2 cores."""


def _timed(cmd: list[str], cwd: Path, env: dict, log: Path) -> tuple[float, int, str]:
    t0 = time.perf_counter()
    with open(log, "w", encoding="utf-8") as f:
        rc = subprocess.call(cmd, cwd=cwd, env=env, stdout=f, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL)
    return time.perf_counter() - t0, rc, log.read_text(encoding="utf-8", errors="replace")


SUMMARY = re.compile(r"^=* ?(\d+ (?:passed|failed|errors?)\b.*) in ([\d.]+)s", re.M)
"""A pytest summary line ("991 passed, 1 skipped in 309.83s", with or without its rules)."""


def _pytest_tiers_s(text: str) -> list[float]:
    """The wall time (s) of each pytest run in ``text``, in order (make test's tiers)."""
    return [float(m.group(2)) for m in SUMMARY.finditer(text)]


def _pytest_counts(text: str) -> dict[str, int]:
    """Passed/failed/... of every pytest summary line in ``text`` (the tiers summed)."""
    out: dict[str, int] = {}
    for line in (m.group(1) for m in SUMMARY.finditer(text)):
        for n, what in re.findall(r"(\d+) (passed|failed|errors?|skipped|xfailed|xpassed|"
                                  r"deselected)", line):
            if what == "deselected":  # each tier deselects the others: not a count
                continue
            key = "errors" if what.startswith("error") else what
            out[key] = out.get(key, 0) + int(n)
    return out


def run(skip_test: bool, say) -> dict:
    head = subprocess.check_output(["git", "rev-parse", "HEAD"], cwd=ROOT, text=True).strip()
    with tempfile.TemporaryDirectory(prefix="palpsim-newcomer-") as tmp:
        tmp_p = Path(tmp)
        clone = tmp_p / "palpsim"
        subprocess.check_call(["git", "clone", "--quiet", "--no-hardlinks", str(ROOT),
                               str(clone)])
        subprocess.check_call(["git", "checkout", "--quiet", head], cwd=clone)
        env = {k: v for k, v in os.environ.items()
               if not k.startswith(("NUMBA_", "PALPSIM_", "VIRTUAL_ENV"))}
        env["XDG_CACHE_HOME"] = str(tmp_p / "cache")
        logs = tmp_p / "logs"
        logs.mkdir()
        res: dict = {"commit": head, "cores": os.cpu_count(), "machine": platform.machine(),
                     "python": platform.python_version()}

        def step(name, cmd):
            say(f"newcomer: {name}: {' '.join(cmd)}")
            s, rc, text = _timed(cmd, clone, env, logs / f"{name}.log")
            res[name + "_s"] = round(s, 1)
            res[name + "_rc"] = rc
            say(f"newcomer: {name}: {s:.1f} s (exit {rc})")
            if rc != 0:
                say(text[-3000:])
            return text

        step("install", ["make", "install"])
        demo = step("demo_cold", ["make", "demo"])
        res["make_demo_total_s"] = round(res["install_s"] + res["demo_cold_s"], 1)
        first = next((ln for ln in demo.replace("\r", "\n").splitlines()
                      if ln.startswith("compiling the simulation kernels")), None)
        res["demo_cold_says_compiling"] = first is not None
        step("demo_warm", [str(clone / ".venv/bin/palpsim"), "demo"])
        check = step("check", ["make", "check"])
        res["check_counts"] = _pytest_counts(check)
        if not skip_test:
            test = step("test", ["make", "test"])
            res["test_counts"] = _pytest_counts(test)
            res["test_tiers_s"] = _pytest_tiers_s(test)
        keep = ROOT / "out" / "newcomer"
        keep.mkdir(parents=True, exist_ok=True)
        for f in logs.iterdir():  # the logs of each step, kept for a look afterwards
            (keep / f.name).write_bytes(f.read_bytes())
        res["logs"] = str(keep.relative_to(ROOT))
    res["targets_s"] = TARGETS_S
    res["targets_met"] = {k: (res.get(k + "_s") is not None and res[k + "_s"] <= v
                              and res.get(k + "_rc", 0) == 0)
                          for k, v in TARGETS_S.items() if k + "_s" in res}
    return res


def readme_block(res: dict) -> str:
    rows = [("install (`make install`)", "install"), ("first `make demo`, install included",
                                                     "make_demo_total"),
            ("second `palpsim demo`", "demo_warm"), ("`make check`", "check"),
            ("`make test`", "test")]
    lines = [f"Measured by `python bench/newcomer.py --write-readme` on commit "
             f"`{res['commit'][:10]}` ({res['cores']} cores, {res['machine']}, Python "
             f"{res['python']}), from a fresh clone with an empty cache folder:", "",
             "| step | seconds | limit |", "|---|---|---|"]
    for label, key in rows:
        if key + "_s" in res:
            lim = TARGETS_S.get(key)
            lines.append(f"| {label} | {res[key + '_s']:.0f} | "
                         f"{'-' if lim is None else f'{lim:.0f}'} |")
    if "test_counts" in res:
        c = res["test_counts"]
        tiers = ", ".join(f"{t:.0f} s" for t in res.get("test_tiers_s", []))
        lines += ["", f"`make test`: {c.get('passed', 0)} passed, {c.get('failed', 0)} failed, "
                      f"{c.get('skipped', 0)} skipped; its pytest runs (parallel tier, "
                      f"real-time tier, paired real-time runs) took {tiers}."]
    missed = [k for k, ok in res.get("targets_met", {}).items() if not ok]
    lines += ["", "Over its limit: " + ", ".join(missed) + "." if missed else
              "Every step within its limit."]
    return "\n".join(lines)


def write_readme(res: dict, path: Path = ROOT / "README.md") -> None:
    text = path.read_text(encoding="utf-8")
    start, end = "<!-- newcomer -->", "<!-- /newcomer -->"
    if start not in text or end not in text:
        raise SystemExit(f"{path}: no {start} ... {end} block to write into")
    a, b = text.index(start) + len(start), text.index(end)
    path.write_text(text[:a] + "\n" + readme_block(res) + "\n" + text[b:], encoding="utf-8")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-test", action="store_true", help="leave out make test")
    ap.add_argument("--write-readme", action="store_true",
                    help="write the figures into README.md's newcomer block")
    ap.add_argument("--json", action="store_true", help="print only the JSON")
    a = ap.parse_args()
    say = (lambda s: None) if a.json else (lambda s: print(s, file=sys.stderr, flush=True))
    res = run(a.skip_test, say)
    print(json.dumps(res, indent=1))
    if a.write_readme:
        write_readme(res)
    ok = all(res.get(k, 0) == 0 for k in res if k.endswith("_rc"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
