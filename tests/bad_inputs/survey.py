"""Runs every case of the corpus as a ``projservo`` subprocess and prints a table.

    python tests/bad_inputs/survey.py [--only ID,ID] [--timeout S] [--json]

Columns: the case, the exit code (``timeout`` when the command ran past ``--timeout``),
stderr line count, whether a traceback was printed, whether the case behaves as expected
(exit code, one line naming the field), and the last stderr line. With ``--json`` one JSON
object (case id -> result) is the last line. Each command gets a model cache holding the
roll180 model when ``$PROJSERVO_CACHE`` has one, and a 4 GB address-space limit.
"""

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path.insert(0, str(HERE))

from cases import CASES  # noqa: E402

TQDM = re.compile(r"\d+%\||it/s\]|s/it\]")


def unwritable_dir(tmp: Path) -> str:
    if os.geteuid() == 0:
        return "/sys"
    ro = tmp / "ro"
    ro.mkdir(exist_ok=True)
    ro.chmod(0o555)
    return str(ro)


def expand(case, tmp: Path) -> list[str]:
    file = tmp / "a_file.txt"
    file.write_text("not a folder\n")
    subs = {
        "bad": str(HERE),
        "roll": str(ROOT / "diagrams" / "roll180.yaml"),
        "rendered": str(ROOT / "diagrams" / "roll180_rendered.yaml"),
        "tmp": str(tmp),
        "file": str(file),
        "ro": unwritable_dir(tmp),
    }
    return [a.format(**subs) for a in case.argv]


def check(case, rc, err_lines) -> bool:
    if rc != case.code:
        return False
    if case.code == 0:
        return True
    if len(err_lines) != 1 or not err_lines[0].startswith("projservo: error: "):
        return False
    msg = err_lines[0][len("projservo: error: ") :]
    return msg.startswith(case.names) and case.says in msg


def _limit():
    resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))


def run_case(case, timeout, cache_src):
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        cache = tmp / "cache"
        if cache_src:
            shutil.copytree(cache_src, cache)
        env = dict(os.environ, PROJSERVO_CACHE=str(cache), DRAKE_ALLOW_NETWORK="meshcat")
        env.pop("PROJSERVO_DEBUG", None)
        cmd = [sys.executable, "-m", "projservo_drake.cli", *expand(case, tmp)]
        try:
            p = subprocess.run(
                cmd,
                capture_output=True,
                text=True,
                timeout=timeout,
                env=env,
                cwd=ROOT,
                preexec_fn=_limit,
                stdin=subprocess.DEVNULL,
            )
        except subprocess.TimeoutExpired:
            return {"rc": "timeout", "lines": 0, "traceback": False, "ok": False, "last": ""}
        lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
        # Progress bars are not errors: keep the lines that are not tqdm's.
        err = [ln for ln in lines if not TQDM.search(ln)]
        return {
            "rc": p.returncode,
            "lines": len(err),
            "traceback": "Traceback" in p.stderr,
            "ok": check(case, p.returncode, err),
            "last": (err[-1] if err else "")[:160],
        }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", help="comma-separated case ids")
    ap.add_argument("--timeout", type=float, default=90.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    only = {s for s in args.only.split(",") if s}
    cache_src = os.environ.get("PROJSERVO_CACHE")
    if cache_src and not Path(cache_src).is_dir():
        cache_src = None
    results = {}
    print("| case | exit | lines | traceback | as expected | last line |")
    print("| --- | --- | --- | --- | --- | --- |")
    for case in CASES:
        if only and case.id not in only:
            continue
        r = run_case(case, args.timeout, cache_src)
        results[case.id] = r
        print(
            f"| {case.id} | {r['rc']} | {r['lines']} | {'yes' if r['traceback'] else 'no'} "
            f"| {'yes' if r['ok'] else 'NO'} | {r['last']} |",
            flush=True,
        )
    bad = [k for k, r in results.items() if not r["ok"]]
    print(f"\n{len(results) - len(bad)}/{len(results)} as expected", file=sys.stderr)
    if args.json:
        print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
