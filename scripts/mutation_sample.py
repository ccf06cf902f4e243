"""Stratified random sample of mutmut's mutants of the core, and the per-area result table.

Used by ``scripts/mutation.sh``; run from the repository root with the project's interpreter.

    python scripts/mutation_sample.py generate           # write mutants/, print the counts per area
    python scripts/mutation_sample.py sample N SEED      # the sampled mutant names, one a line
    python scripts/mutation_sample.py pending N SEED     # those of them without a result yet
    python scripts/mutation_sample.py table N SEED       # the per-area table of its results

The sample is stratified by area with proportional allocation (largest remainders, so the sizes
sum to N); inside an area the mutants with the N_area smallest keys sha256("SEED:name") are
taken, so a mutant's selection does not depend on the order in which files are walked.  Mutants
listed in ``scripts/mutation_equivalent.txt`` (name, then the reason) are counted as equivalent
and left out of the kill rate's denominator.
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
from collections import Counter
from pathlib import Path

AREAS = ("lie", "cameras", "geometry", "optim", "render", "metrics")
EQUIVALENT_FILE = Path("scripts/mutation_equivalent.txt")


def area_of(name: str) -> str:
    part = name.split(".")[1]
    return "metrics" if part == "refine" else part


def _mutmut_state():
    from mutmut.configuration import config
    from mutmut.utils.file_utils import walk_mutatable_files

    config()
    return walk_mutatable_files


def generate() -> None:
    from mutmut import __main__ as mm

    mm.set_mutant_under_test("mutant_generation")
    mm.config()
    os.makedirs(mm.get_mutants_dir(), exist_ok=True)
    mm.copy_src_dir()
    mm.copy_also_copy_files()
    mm.setup_source_paths()
    mm.store_lines_covered_by_tests()
    mm.create_mutants(int(os.environ.get("MUTATION_GEN_JOBS", "1")))


def all_results() -> dict[str, int | None]:
    from mutmut.mutation.data import SourceFileMutationData

    walk = _mutmut_state()
    out: dict[str, int | None] = {}
    for path in walk():
        m = SourceFileMutationData(path=path)
        m.load()
        for key, code in m.exit_code_by_key.items():
            out[key.replace("__init__.", "")] = code
    return out


def _key(seed: int, name: str) -> str:
    return hashlib.sha256(f"{seed}:{name}".encode()).hexdigest()


def sample(n: int, seed: int) -> list[str]:
    names = sorted(all_results())
    by_area: dict[str, list[str]] = {a: [] for a in AREAS}
    for name in names:
        by_area[area_of(name)].append(name)
    total = len(names)
    quota = {a: n * len(v) / total for a, v in by_area.items()}
    alloc = {a: math.floor(q) for a, q in quota.items()}
    rest = n - sum(alloc.values())
    for a in sorted(AREAS, key=lambda a: (alloc[a] - quota[a], a))[:rest]:
        alloc[a] += 1
    chosen: list[str] = []
    for a in AREAS:
        ranked = sorted(by_area[a], key=lambda name: _key(seed, name))
        chosen += ranked[: alloc[a]]
    return sorted(chosen)


def equivalent_names() -> set[str]:
    if not EQUIVALENT_FILE.exists():
        return set()
    out = set()
    for line in EQUIVALENT_FILE.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            out.add(line.split()[0])
    return out


def status(code: int | None) -> str:
    from mutmut.stats import status_by_exit_code

    return status_by_exit_code[code]


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (c - h, c + h)


def table(n: int, seed: int) -> None:
    results = all_results()
    chosen = sample(n, seed)
    equiv = equivalent_names()
    population = Counter(area_of(k) for k in results)
    cols = ("killed", "survived", "timeout", "no tests", "equivalent", "other", "pending")
    rows: dict[str, Counter] = {a: Counter() for a in AREAS}
    survivors = []
    for name in chosen:
        s = status(results[name])
        if s == "not checked":
            s = "pending"
        elif name in equiv:
            s = "equivalent"
        elif s not in cols:
            s = "other"
        rows[area_of(name)][s] += 1
        if s in ("survived", "no tests", "other"):
            survivors.append(f"{name}  ({status(results[name])})")
    print(f"sample: {n} of {sum(population.values())} mutants, seed {seed}, stratified by area")
    head = f"{'area':<9} {'mutants':>7} {'sampled':>7} " + " ".join(f"{c:>10}" for c in cols)
    print(head + f" {'kill rate':>9}")
    tot: Counter = Counter()
    for a in AREAS:
        r = rows[a]
        tot.update(r)
        nonequiv = sum(r.values()) - r["equivalent"] - r["pending"]
        dead = r["killed"] + r["timeout"]
        rate = f"{100 * dead / nonequiv:8.1f}%" if nonequiv else "        -"
        print(f"{a:<9} {population[a]:>7} {sum(r.values()):>7} "
              + " ".join(f"{r[c]:>10}" for c in cols) + f" {rate}")
    nonequiv = sum(tot.values()) - tot["equivalent"] - tot["pending"]
    dead = tot["killed"] + tot["timeout"]
    lo, hi = wilson(dead, nonequiv)
    print(f"{'total':<9} {sum(population.values()):>7} {sum(tot.values()):>7} "
          + " ".join(f"{tot[c]:>10}" for c in cols)
          + (f" {100 * dead / nonequiv:8.1f}%" if nonequiv else ""))
    if nonequiv:
        print(f"kill rate over non-equivalent mutants (killed + timeout): {dead}/{nonequiv} = "
              f"{100 * dead / nonequiv:.1f} % "
              f"(95 % Wilson interval {100 * lo:.1f}-{100 * hi:.1f} %)")
    if survivors:
        print("not killed:")
        for s in survivors:
            print("  " + s)


def main(argv: list[str]) -> None:
    cmd = argv[0]
    if cmd == "generate":
        generate()
        counts = Counter(area_of(k) for k in all_results())
        print("mutants per area:", dict(counts), "total", sum(counts.values()), file=sys.stderr)
    elif cmd == "sample":
        print("\n".join(sample(int(argv[1]), int(argv[2]))))
    elif cmd == "pending":
        results = all_results()
        print("\n".join(n for n in sample(int(argv[1]), int(argv[2])) if results[n] is None))
    elif cmd == "table":
        table(int(argv[1]), int(argv[2]))
    else:
        raise SystemExit(f"unknown command {cmd!r}")


if __name__ == "__main__":
    main(sys.argv[1:])
