"""SHA-256 digests of what every shipped scenario writes: the refactoring guard.

Runs ``waterflood run NAME --controller all`` (plant FMU) on every shipped scenario and ``waterflood wavecode
NAME`` on the wave-code scenarios, each into ``OUT/NAME`` with no plots, then prints and writes the SHA-256 of
every CSV it wrote (``results.csv``, ``table3.csv``, the step and wave-code tables). Run it on two checkouts and
compare the two JSON files::

    python benchmarks/output_digest.py --out /tmp/before          # on the old commit
    python benchmarks/output_digest.py --out /tmp/after           # on the new one
    python benchmarks/output_digest.py --compare /tmp/before/digests.json /tmp/after/digests.json

The second form exits 1 and names every file whose bytes differ, or that only one side wrote.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import time
from pathlib import Path


def _waterflood(*args: str, cwd: Path) -> None:
    cmd = [sys.executable, "-c", "import sys; from cosim.cli import main; sys.exit(main())", *args]
    subprocess.run(cmd, cwd=cwd, check=True, stdout=subprocess.DEVNULL)


def _digests(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*.csv"))
    }


def run(out: Path) -> dict[str, str]:
    from cosim.scenario import shipped_files

    out.mkdir(parents=True, exist_ok=True)
    digests: dict[str, str] = {}
    for name in shipped_files("scenarios"):
        t0 = time.perf_counter()
        _waterflood("run", name, "--controller", "all", "--no-plots", "--no-progress", "--out", f"run/{name}", cwd=out)
        if "wavecode" in name:  # the scenarios with frames to decode
            _waterflood("wavecode", name, "--no-plots", "--no-progress", "--out", f"wavecode/{name}", cwd=out)
        print(f"{name}: {time.perf_counter() - t0:.1f} s", flush=True)
    for sub in ("run", "wavecode"):
        if (out / sub).is_dir():
            digests.update({f"{sub}/{k}": v for k, v in _digests(out / sub).items()})
    (out / "digests.json").write_text(json.dumps(digests, indent=1) + "\n")
    for k, v in digests.items():
        print(f"{v[:16]}  {k}")
    return digests


def compare(a: Path, b: Path) -> int:
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    bad = sorted(k for k in set(da) | set(db) if da.get(k) != db.get(k))
    for k in bad:
        print(f"differs: {k} ({da.get(k, 'missing')[:16]} vs {db.get(k, 'missing')[:16]})")
    print(f"{len(set(da) | set(db)) - len(bad)} files identical, {len(bad)} differ")
    return 1 if bad else 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--out", type=Path, help="folder to run every shipped scenario into")
    g.add_argument("--compare", nargs=2, type=Path, metavar=("BEFORE", "AFTER"), help="two digests.json files")
    args = p.parse_args()
    if args.compare:
        return compare(*args.compare)
    run(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
