"""IPOP/BIPOP restarts on Rastrigin: success rate of sb3-es's RestartStrategy next to pycma's fmin2.

Rastrigin f(x) = 10 n + sum(x_i^2 - 10 cos(2 pi x_i)), n = 10, x0 uniform in [-4, 4]^n (one per
seed, used by both libraries and by every restart), sigma0 = 2, target f < 1e-8, the same evaluation
budget for both. pycma runs ``cma.fmin2(f, x0, 2, options, restarts=9, incpopsize=2)`` (IPOP-CMA-ES)
or with ``bipop=True``.

    python benchmarks/restarts_rastrigin.py --seeds 20 --budget 200000
"""

from __future__ import annotations

import argparse
import math
import time
import warnings

import numpy as np

from sb3_es.strategies import STRATEGIES, RestartStrategy

TARGET = 1e-8
SIGMA0 = 2.0


def rastrigin(x: np.ndarray) -> np.ndarray:
    """Rastrigin on rows of ``x`` (global minimum 0 at x = 0)."""
    x = np.atleast_2d(x)
    return 10 * x.shape[1] + np.sum(x**2 - 10 * np.cos(2 * np.pi * x), axis=1)


def initial_point(seed: int, n: int) -> np.ndarray:
    return np.random.default_rng(1000 + seed).uniform(-4, 4, n)


def run_ours(strategy: str, regime: str | None, seed: int, n: int, budget: int, **options) -> tuple[float, int, int]:
    """(best f, evaluations, restarts) of one run; ``regime=None``: the plain strategy."""
    cls = STRATEGIES[strategy]
    x0 = initial_point(seed, n)
    if regime is None:
        es = cls(n, SIGMA0, mean0=x0, seed=seed)
    else:
        es = RestartStrategy(cls, n, SIGMA0, mean0=x0, seed=seed, regime=regime, **options)
    evals, best = 0, math.inf
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # degeneracy-guard warnings of converged runs
        while evals < budget and best >= TARGET:
            if regime is None and (es.sigma < 1e-12 * SIGMA0 or es.n_resets > 0):
                break  # a single run has converged (its first restart criterion): it cannot progress
            x = es.ask()
            f = rastrigin(x)
            es.tell(x, f)
            evals += len(f)
            best = min(best, float(f.min()))
    return best, evals, getattr(es, "restarts", 0)


def run_pycma(regime: str | None, seed: int, n: int, budget: int) -> tuple[float, int, int]:
    """(best f, evaluations, restarts) of ``cma.fmin2`` with the same x0, sigma0, target and budget."""
    import cma

    options = {"ftarget": TARGET, "maxfevals": budget, "seed": seed + 1, "verbose": -9}
    restarts = 0 if regime is None else 9
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, es = cma.fmin2(
            lambda x: float(rastrigin(np.asarray(x))[0]),
            initial_point(seed, n),
            SIGMA0,
            options,
            restarts=restarts,
            incpopsize=2,
            bipop=regime == "bipop",
        )
    return float(es.result.fbest), int(es.result.evaluations), len(es.all_stoppings) - 2 if regime else 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--budget", type=int, default=200_000)
    parser.add_argument("--n", type=int, default=10)
    parser.add_argument("--strategies", nargs="+", default=["cma"], choices=sorted(STRATEGIES))
    parser.add_argument("--regimes", nargs="+", default=["none", "ipop", "bipop"])
    parser.add_argument("--restart-from", default="mean0", choices=["mean0", "best"])
    parser.add_argument("--no-pycma", action="store_true")
    args = parser.parse_args()
    print(f"Rastrigin n={args.n}, x0 ~ U[-4, 4]^n, sigma0={SIGMA0}, target {TARGET:g}, budget {args.budget}")
    print(f"seeds 0..{args.seeds - 1}")
    print(f"{'optimizer':<34} {'success':>8} {'median best f':>14} {'mean evals':>11} {'mean restarts':>14} {'s/run':>7}")
    for regime in args.regimes:
        reg = None if regime == "none" else regime
        rows = [(f"sb3-es {s} {regime}" + (f" from {args.restart_from}" if reg else ""), s) for s in args.strategies]
        if not args.no_pycma:
            rows.append((f"pycma fmin2 {regime}", None))
        for label, strategy in rows:
            results, start = [], time.perf_counter()
            for seed in range(args.seeds):
                if strategy is None:
                    results.append(run_pycma(reg, seed, args.n, args.budget))
                else:
                    opts = {"restart_from": args.restart_from} if reg else {}
                    results.append(run_ours(strategy, reg, seed, args.n, args.budget, **opts))
            elapsed = (time.perf_counter() - start) / args.seeds
            best = np.array([r[0] for r in results])
            success = int(np.sum(best < TARGET))
            print(
                f"{label:<34} {success:>4}/{args.seeds:<3} {np.median(best):>14.3g} "
                f"{np.mean([r[1] for r in results]):>11.0f} {np.mean([r[2] for r in results]):>14.1f} {elapsed:>7.2f}"
            )


if __name__ == "__main__":
    main()
