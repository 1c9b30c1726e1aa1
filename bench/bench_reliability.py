"""Issue 15's acceptance run: a fresh set of bad inputs of its seven kinds, each run as a user would.

Every case builds its inputs into a fresh temporary folder (copies of sample_sessions/kitchen,
small synthetic sessions, scenes, special files; big inputs generated there, never committed),
runs one CLI command in a subprocess with a 30 s timeout and an address-space limit, and is
classified:

- ok-error: exit 2, stderr exactly one line starting ``Error:``, nothing half-written left;
- ok-warning: exit 0, a warning line, and the case's own check of the result passes;
- ok-result: exit 0 and the case's check passes, for the cases (marked ``stated``) where the right
  answer is a plain result said in the output (e.g. a rerun after a damaged cache entry);
- internal: exit 1 or a traceback;  hang: over 30 s;  memory: killed or MemoryError at the limit;
- cache-damage: a good result in the work folder was lost or changed, ``status`` can't read the
  folder, or a temporary folder was left behind;
- wrong: any other outcome (exit 2 with several lines, exit 0 with no warning or a wrong result).

Usage::

    PYTHONPATH=. nice -n 5 .venv/bin/python bench/bench_reliability.py [--quick] [--only ID ...]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.reliability_cases import all_cases
from bench.reliability_inputs import kitchen

TIMEOUT_S = 30.0
MEMORY_LIMIT = 6 << 30
COLUMNS = ("ok-error", "ok-warning", "ok-result", "internal", "hang", "memory", "cache-damage", "wrong")
KINDS = {
    1: "exhausting inputs",
    2: "silently wrong poses",
    3: "cache / atomic swap",
    4: "user mistakes (exit 1)",
    5: "special files",
    6: "exit codes / messages",
    7: "damaged but accepted",
}
WARNING = re.compile(r"^\s*warning\b", re.I)


@dataclass
class Outcome:
    code: int | None  # None: timed out
    out: str
    err: str
    seconds: float
    d: Path

    @property
    def lines(self) -> list[str]:
        return [x for x in self.err.splitlines() if x.strip()]

    def json(self) -> Any:
        try:
            return json.loads(self.out)
        except ValueError:
            return None

    def warned(self) -> bool:
        if any(WARNING.search(x) for x in self.lines + self.out.splitlines()):
            return True
        doc = self.json()
        if isinstance(doc, dict) and isinstance(doc.get("summary"), dict):
            doc = doc["summary"]
        return isinstance(doc, dict) and bool(doc.get("warnings"))


Check = Callable[[Outcome], "str | None"]


@dataclass
class Case:
    """One bad input. ``args`` may name ``{d}`` (the case folder), ``{k}`` (a kitchen copy),
    ``{s}`` (what ``build`` returned) and ``{w}`` (the work folder)."""

    id: str
    kind: int
    args: list[str]
    build: Callable[[Path], Any] | None = None
    expect: str = "either"  # error | warning | either
    check: Check | None = None  # what a correct exit-0 result is
    env: dict[str, str] = field(default_factory=dict)
    work: bool = False  # a good fuse of {k} in {w} first; checked after
    cache: str = "intact"  # intact: the good fuse unchanged; valid: readable, up to date or stale
    before: Callable[[Path], Any] | None = None  # runs after the good fuse, before the command
    action: Callable[[Case, Path, list[str]], Outcome] | None = None  # instead of a plain run
    absent: tuple[str, ...] = ()  # paths (under {d}) that must not exist after an error
    stated: bool = False  # the check reads what the output says: a correct result needs no warning
    quick: bool = False


def _limits() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    os.setsid()


def cli(args: list[str], d: Path, env: dict[str, str] | None = None, timeout: float = TIMEOUT_S) -> Outcome:
    """Run ``occlugrasp ARGS`` in ``d`` under the limits; a timeout kills its process group."""
    full_env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1]), **(env or {})}
    full_env.pop("OCCLUGRASP_DEBUG", None)
    t = time.perf_counter()
    p = subprocess.Popen(
        [sys.executable, "-m", "occlugrasp_cli", *args],
        cwd=d,
        env=full_env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        errors="replace",
        preexec_fn=_limits,
    )
    try:
        out, err = p.communicate(timeout=timeout)
        code: int | None = p.returncode
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate()
        code = None
    return Outcome(code, out, err, time.perf_counter() - t, d)


def _fill(args: list[str], values: dict[str, str]) -> list[str]:
    return [a.format(**values) for a in args]


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _fuse_hashes(w: Path) -> dict[str, str]:
    return {p.name: _sha(p) for p in sorted((w / "fuse").iterdir()) if p.is_file()}


_BASE: dict[str, Path] = {}


def _good_work(d: Path) -> None:
    """``d/k`` (kitchen) and ``d/w`` holding its good fuse (made once, copied)."""
    if "root" not in _BASE:
        root = Path(tempfile.mkdtemp(prefix="rel-base-"))
        kitchen(root)
        o = cli(["fuse", "k", "--workdir", "w"], root, timeout=120)
        if o.code != 0:
            raise SystemExit(f"the baseline fuse failed: {o.err}")
        _BASE["root"] = root
    root = _BASE["root"]
    if not (d / "k").exists():
        shutil.copytree(root / "k", d / "k")
    shutil.copytree(root / "w", d / "w")
    # the manifest names the session by its absolute path: the copy's own
    m = d / "w" / "fuse" / "manifest.json"
    m.write_text(m.read_text().replace(str(root / "k"), str(d / "k")))


def _leftovers(d: Path) -> list[str]:
    return [str(p.relative_to(d)) for p in d.rglob("*") if ".tmp-" in p.name or ".old-" in p.name]


def _cache_problem(case: Case, d: Path, before: dict[str, str]) -> str | None:
    o = cli(["status", "k", "--workdir", "w", "--json"], d)
    doc = o.json()
    if o.code != 0 or not isinstance(doc, dict):
        return f"status fails afterwards: {o.code} {o.err.strip()[:200]}"
    fuse = next(s for s in doc["stages"] if s["stage"] == "fuse")
    if case.cache == "intact":
        if fuse["state"] != "up to date":
            return f"fuse is {fuse['state']} ({fuse['reason']}) afterwards"
        if _fuse_hashes(d / "w") != before:
            return "the good fuse's files changed"
        return None
    if fuse["state"] == "missing":
        return f"the good fuse is lost ({fuse['reason']})"
    if fuse["state"] == "up to date":
        manifest = json.loads((d / "w" / "fuse" / "manifest.json").read_text())
        now = _fuse_hashes(d / "w")
        bad = [n for n, h in manifest["outputs"].items() if now.get(n) != h]
        if bad:
            return f"up to date but {bad} differ from the manifest"
    return None


def classify(case: Case, o: Outcome, d: Path) -> tuple[str, str]:
    err = o.err
    if o.code is None:
        return "hang", f"over {TIMEOUT_S:.0f} s"
    if o.code < 0 or "MemoryError" in err or "bad_alloc" in err or "Cannot allocate memory" in err:
        return "memory", f"exit {o.code}: {err.strip()[-200:]}"
    if o.code == 1 or "Traceback" in err or "Internal error" in err:
        return "internal", f"exit {o.code}: {err.strip()[-300:]}"
    if o.code == 2:
        lines = o.lines
        if case.expect == "warning":
            return "wrong", f"exit 2 where a warning and a result are expected: {err.strip()[:300]}"
        if len(lines) != 1 or not lines[0].startswith("Error:"):
            return "wrong", f"exit 2 with {len(lines)} stderr lines: {err.strip()[:300]}"
        left = _leftovers(d) + [a for a in case.absent if (d / a).exists()]
        if left:
            return "cache-damage", f"half-written after the error: {left[:3]}"
        return "ok-error", lines[0][:160]
    if o.code == 0:
        if case.expect == "error":
            return "wrong", f"exit 0 where an error is expected: {(err + o.out).strip()[:300]}"
        problem = case.check(o) if case.check is not None else None
        if problem is not None:
            return "wrong", f"exit 0, wrong result: {problem}"
        if not o.warned():
            if case.stated and case.check is not None:
                return "ok-result", "the correct result, said in the output (no warning)"
            return "wrong", f"exit 0 without a warning: {(err + o.out).strip()[:200]}"
        return "ok-warning", next((x for x in o.lines if WARNING.search(x)), "(warnings in the JSON)")[:160]
    return "wrong", f"exit {o.code}: {err.strip()[:300]}"


def run_case(case: Case, keep: bool) -> tuple[str, str, float]:
    d = Path(tempfile.mkdtemp(prefix="rel-" + re.sub(r"[^A-Za-z0-9_.=-]", "_", case.id)[:40] + "-"))
    try:
        values = {"d": str(d), "k": "k", "w": "w", "s": ""}
        if case.work:
            _good_work(d)
        if case.build is not None:
            built = case.build(d)
            values["s"] = str(built) if built is not None else ""
        before = _fuse_hashes(d / "w") if case.work else {}
        if case.before is not None:
            case.before(d)
        args = _fill(case.args, values)
        o = case.action(case, d, args) if case.action else cli(args, d, case.env)
        verdict, why = classify(case, o, d)
        if case.work and verdict in ("ok-error", "ok-warning"):
            problem = _cache_problem(case, d, before)
            if problem is not None:
                verdict, why = "cache-damage", problem
        return verdict, why, o.seconds
    except Exception as exc:  # a builder's fault is the bench's, shown as such
        return "wrong", f"bench error: {type(exc).__name__}: {exc}", 0.0
    finally:
        if not keep:
            shutil.rmtree(d, ignore_errors=True)
        else:
            print(f"  kept {d}")


def table(rows: list[tuple[Case, str, str, float]]) -> str:
    head = f"| kind | cases | {' | '.join(COLUMNS)} |"
    out = [head, "|" + "---|" * (len(COLUMNS) + 2)]
    total: Counter[str] = Counter()
    for kind, name in KINDS.items():
        c = Counter(v for case, v, _, _ in rows if case.kind == kind)
        n = sum(c.values())
        total.update(c)
        out.append(f"| {kind} {name} | {n} | " + " | ".join(str(c[x]) for x in COLUMNS) + " |")
    out.append(f"| all | {sum(total.values())} | " + " | ".join(str(total[x]) for x in COLUMNS) + " |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="+", metavar="ID", help="run these cases (a prefix selects several)")
    ap.add_argument("--quick", action="store_true", help="a subset: a few cases of each kind")
    ap.add_argument("--kind", type=int, action="append", help="only cases of this kind (repeatable)")
    ap.add_argument("--list", action="store_true", help="list the cases and stop")
    ap.add_argument("--keep", action="store_true", help="keep each case's folder")
    ap.add_argument("--verbose", "-v", action="store_true", help="print every case's verdict")
    a = ap.parse_args()
    cases = all_cases()
    ids = [c.id for c in cases]
    dup = [i for i, n in Counter(ids).items() if n > 1]
    if dup:
        raise SystemExit(f"duplicate case ids: {dup}")
    if a.only:
        cases = [c for c in cases if any(c.id == x or c.id.startswith(x) for x in a.only)]
    if a.kind:
        cases = [c for c in cases if c.kind in a.kind]
    if a.quick:
        cases = [c for c in cases if c.quick]
    if a.list:
        for c in cases:
            print(f"{c.kind} {c.id}: {' '.join(c.args)}")
        print(f"{len(cases)} cases")
        return
    rows = []
    t0 = time.perf_counter()
    for i, case in enumerate(cases):
        verdict, why, seconds = run_case(case, a.keep)
        rows.append((case, verdict, why, seconds))
        if a.verbose or not verdict.startswith("ok"):
            print(f"[{i + 1}/{len(cases)}] {verdict:12s} {case.id} ({seconds:.1f} s): {why}", flush=True)
    print(f"\n{len(cases)} cases in {time.perf_counter() - t0:.0f} s\n")
    print(table(rows))
    failures = [(c, v, w) for c, v, w, _ in rows if not v.startswith("ok")]
    if failures:
        print("\nfailures:")
        for c, v, w in failures:
            print(f"  {c.id} [kind {c.kind}] {v}: {w}")
    if "root" in _BASE:
        shutil.rmtree(_BASE["root"], ignore_errors=True)
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
