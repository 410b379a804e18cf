"""ES update cost: ask + tell milliseconds per generation, sb3-es strategies beside pycma and cmaes.

    python benchmarks/strategy_overhead.py [--skip-full-6392] [--pycma-6392]

Rows: full CMA at n = 102 and 1000 (ours, pycma, cmaes); sep-CMA and CSA at n = 6392 (ours, pycma
diagonal, cmaes SepCMA); full CMA at n = 6392 (Humanoid-v4's linear policy, lambda = 128) amortized
over two eigendecomposition intervals, in a subprocess so that its peak memory (ru_maxrss, and
numpy's traced peak) is its own. Fitness is a random vector: only the update cost is measured.
Targets (issue "Core"): no slower than pycma at 102 and 1000; sep-CMA and CSA <= 5 ms at 6392;
full CMA at 6392 <= 1 s per generation amortized with peak memory <= 3 n x n float64.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
import tracemalloc
import warnings

import numpy as np

warnings.filterwarnings("ignore")


def time_ours(cls, n, lam, generations):
    es = cls(n, 0.1, population_size=lam, seed=0)
    rng = np.random.default_rng(0)
    x = es.ask()
    es.tell(x, rng.standard_normal(lam))  # warm-up
    start = time.perf_counter()
    for _ in range(generations):
        x = es.ask()
        es.tell(x, rng.standard_normal(lam))
    return (time.perf_counter() - start) / generations * 1e3, es


def time_pycma(n, lam, generations, diagonal=False):
    import cma

    opts = {"popsize": lam, "verbose": -9, "seed": 1, "CMA_diagonal": diagonal}
    es = cma.CMAEvolutionStrategy(np.zeros(n), 0.1, opts)
    rng = np.random.default_rng(0)
    es.tell(es.ask(), list(rng.standard_normal(lam)))
    start = time.perf_counter()
    for _ in range(generations):
        es.tell(es.ask(), list(rng.standard_normal(lam)))
    return (time.perf_counter() - start) / generations * 1e3


def time_cmaes(n, lam, generations, sep=False):
    import cmaes

    cls = cmaes.SepCMA if sep else cmaes.CMA
    es = cls(mean=np.zeros(n), sigma=0.1, population_size=lam, seed=1)
    rng = np.random.default_rng(0)

    def generation():
        xs = [es.ask() for _ in range(es.population_size)]
        es.tell(list(zip(xs, rng.standard_normal(lam), strict=True)))

    generation()
    start = time.perf_counter()
    for _ in range(generations):
        generation()
    return (time.perf_counter() - start) / generations * 1e3


def full_cma_6392_child(lam: int) -> None:
    """Runs in a subprocess: amortized ms/generation of full CMA at n = 6392 and its peak memory.

    The decomposition is computed in ``tell`` (the background thread switched off): with no evaluation
    to overlap, the background path's ask + tell time would only show the waits for the thread;
    benchmarks/cma_humanoid.py measures it in training.
    """
    import sb3_es.strategies.cma as cma_module
    from sb3_es.strategies import CMAStrategy

    cma_module.BACKGROUND_MIN_N = 10**9
    n = 6392
    tracemalloc.start()
    es = CMAStrategy(n, 0.01, population_size=lam, seed=0)
    rng = np.random.default_rng(0)
    generations = 2 * es.eigen_interval
    start = time.perf_counter()
    for _ in range(generations):
        x = es.ask()
        es.tell(x, rng.standard_normal(lam))
    elapsed = time.perf_counter() - start
    _, traced_peak = tracemalloc.get_traced_memory()
    print(
        json.dumps(
            {
                "ms_per_generation": elapsed / generations * 1e3,
                "generations": generations,
                "eigen_interval": es.eigen_interval,
                "traced_peak_bytes": traced_peak,
                "maxrss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                "nxn_bytes": n * n * 8,
            }
        )
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--skip-full-6392", action="store_true", help="skip full CMA at n = 6392 (about 2 minutes)")
    parser.add_argument("--pycma-6392", action="store_true", help="also time pycma full CMA at n = 6392 (slow)")
    parser.add_argument("--child", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        full_cma_6392_child(args.child)
        return
    from sb3_es.strategies import CMAStrategy, CSAStrategy, SepCMAStrategy, default_population_size, paper_population_size

    print(f"{'case':<28}{'lambda':>7}{'sb3-es ms':>11}{'pycma ms':>10}{'cmaes ms':>10}")
    for n in (102, 1000):
        lam = default_population_size(n)
        gens = 400 if n == 102 else 96  # n=1000: 12 eigendecompositions (every 8 generations)
        ours, _ = time_ours(CMAStrategy, n, lam, gens)
        print(f"{f'CMA n={n}':<28}{lam:>7}{ours:>11.2f}{time_pycma(n, lam, gens):>10.2f}{time_cmaes(n, lam, gens):>10.2f}")
    n = 6392
    for lam in (default_population_size(n), paper_population_size(n)):
        ours, _ = time_ours(SepCMAStrategy, n, lam, 50)
        pycma, cmaes_ms = time_pycma(n, lam, 20, True), time_cmaes(n, lam, 20, True)
        print(f"{'sep-CMA n=6392':<28}{lam:>7}{ours:>11.2f}{pycma:>10.2f}{cmaes_ms:>10.2f}")
        ours, _ = time_ours(CSAStrategy, n, lam, 50)
        print(f"{'CSA n=6392':<28}{lam:>7}{ours:>11.2f}{'-':>10}{'-':>10}")
    if args.skip_full_6392:
        return
    for lam in (default_population_size(n), paper_population_size(n)):
        cmd = [sys.executable, __file__, "--child", str(lam)]
        r = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1])
        pycma = f"{time_pycma(n, lam, 2 * r['eigen_interval']):>10.0f}" if args.pycma_6392 else f"{'(skip)':>10}"
        print(f"{'CMA n=6392 (amortized)':<28}{lam:>7}{r['ms_per_generation']:>11.0f}{pycma}{'-':>10}")
        print(
            f"    {r['generations']} generations, eigendecomposition every {r['eigen_interval']}; peak memory: "
            f"numpy traced {r['traced_peak_bytes'] / r['nxn_bytes']:.2f} x (n x n float64), "
            f"process maxrss {r['maxrss_bytes'] / 2**20:.0f} MiB = {r['maxrss_bytes'] / r['nxn_bytes']:.2f} x n x n "
            "(interpreter and libraries included)"
        )


if __name__ == "__main__":
    main()
