"""Interpreter start-up cost of the rl-zoo3 startup hook (target: <= 20 ms more than without it).

    python benchmarks/startup.py [--runs 40]

Both variants start ``python -S`` and then run ``site.main()`` by hand, so they differ only in
whether ``sb3_es.pth`` is processed; the median wall time of each over ``--runs`` starts is printed,
alternating the two to share the machine's noise. ``python -c pass`` with site enabled (the normal
case, hook included) is printed too.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

WITH_HOOK = "import site; site.main()"
WITHOUT_HOOK = (
    "import site\n"
    "_add = site.addpackage\n"
    "site.addpackage = lambda d, name, known: known if name in ('sb3_es.pth', 'sb3_es.start') else _add(d, name, known)\n"
    "site.main()"
)


def wall(args: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, *args], check=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=40)
    args = parser.parse_args()
    probe = "\nimport sys; print(any(type(f).__name__ == 'ZooFinder' for f in sys.meta_path))"
    active = [
        subprocess.run([sys.executable, "-S", "-c", code + probe], capture_output=True, text=True, check=True).stdout.strip()
        for code in (WITH_HOOK, WITHOUT_HOOK)
    ]
    print(f"hook active: with={active[0]}, without={active[1]} (must be True, False)")
    with_hook, without_hook, plain = [], [], []
    for _ in range(args.runs):
        with_hook.append(wall(["-S", "-c", WITH_HOOK]))
        without_hook.append(wall(["-S", "-c", WITHOUT_HOOK]))
        plain.append(wall(["-c", "pass"]))
    a, b = statistics.median(with_hook) * 1e3, statistics.median(without_hook) * 1e3
    print(f"median start-up with the hook:    {a:6.1f} ms")
    print(f"median start-up without the hook: {b:6.1f} ms")
    print(f"difference:                       {a - b:6.1f} ms (target <= 20 ms)")
    print(f"python -c pass (site enabled):    {statistics.median(plain) * 1e3:6.1f} ms")


if __name__ == "__main__":
    main()
