"""The best candidate of a training run: the highest finite training fitness any candidate reached, its weights, and
the observation statistics its fitness was measured with (:class:`BestCandidateMixin`), and its optional
re-evaluation (``reevaluate_best_after``). No ES math lives here.

A candidate's training fitness is one noisy measurement (``n_eval_episodes`` episodes from random initial states): the
best of thousands of such measurements is mostly the luckiest, and without a re-evaluation it stays the best candidate
for the rest of the run. The paper's code (Wong et al., arXiv:2402.06912, 2024) re-evaluates a best candidate that no
generation has replaced for more than 5 generations and keeps the new measurement in place of the old one, so that a
lucky one gives way to the candidates that are really better. ``reevaluate_best_after=k`` does the same: the
re-evaluation is one more row of the generation (the best candidate's weights, ``n_eval_episodes`` episodes, the
generation's frozen observation statistics), evaluated with the candidates but not told to the strategy. It changes
nothing of the search: its episodes have their own seeds (from the model's seed and the generation, not from the
episode RNG of the candidates) and its observations stay out of the VecNormalize statistics, so the strategy follows
the run without re-evaluation generation by generation; only which candidate is the best differs. Its steps are
environment steps all the same: counted in ``num_timesteps`` and seen by the callbacks.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd

from sb3_es.common.obs_statistics import ObsMoments, running_mean_std
from sb3_es.policies import LinearPolicy


class BestCandidateMixin:
    """``best_candidate``, ``best_fitness`` and ``best_candidate_obs_rms`` of :class:`~sb3_es.common.base_es.BaseES`
    (mixed in before ``BaseAlgorithm``; saved with the model), updated after every generation's ``tell``."""

    policy: LinearPolicy
    best_candidate: np.ndarray | None
    best_fitness: float
    best_candidate_obs_rms: RunningMeanStd | None
    reevaluate_best_after: int | None
    #: re-evaluations of the best candidate so far (logged as ``train/best_reevaluations``)
    n_best_reevaluations: int
    #: generations since the best candidate was last set or re-evaluated
    _best_unchanged_generations: int
    #: seeds the re-evaluations' episodes (with the generation), apart from the candidates' episode RNG
    _reevaluation_entropy: int | None
    n_eval_episodes: int
    strategy: Any

    def _best_reevaluation_due(self) -> bool:
        """Whether the coming generation re-evaluates the best candidate: it has been unchanged for more than
        ``reevaluate_best_after`` generations once this one ends (the paper's code: 5)."""
        k = self.reevaluate_best_after
        return k is not None and self.best_candidate is not None and self._best_unchanged_generations >= k

    def _reevaluation_seeds(self) -> np.ndarray:
        """The reset seeds of the coming generation's re-evaluation, (1, ``n_eval_episodes``): drawn from the
        model's seed and the generation, not from the candidates' episode RNG, so the candidates' episodes are those
        of a run without re-evaluation."""
        rng = np.random.default_rng([self._reevaluation_entropy, self.strategy.generation])
        return rng.integers(0, 2**31 - 1, size=(1, self.n_eval_episodes))

    def _update_best_candidate(
        self, candidates: np.ndarray, fitness: np.ndarray, obs_rms: ObsMoments | None, reevaluated: float | None = None
    ) -> None:
        """Keep the generation's best candidate if its fitness beats ``best_fitness`` (NaN and +-inf never do).

        :param candidates: the generation's candidates, one row each
        :param fitness: their training fitness (NaN for a candidate with a non-finite observation)
        :param obs_rms: the observation statistics frozen for the generation (None without normalization)
        :param reevaluated: the best candidate's fitness measured again in this generation (with ``obs_rms``), which
            replaces ``best_fitness`` before the comparison (a non-finite one: -inf, any finite fitness beats it);
            None: no re-evaluation
        """
        self._best_unchanged_generations += 1
        if reevaluated is not None:
            self.best_fitness = float(reevaluated) if math.isfinite(reevaluated) else -math.inf
            self.best_candidate_obs_rms = running_mean_std(obs_rms)
            self._best_unchanged_generations = 0
            self.n_best_reevaluations += 1
        finite = np.isfinite(fitness)
        if finite.any():
            best = int(np.argmax(np.where(finite, fitness, -np.inf)))
            if fitness[best] > self.best_fitness:
                self.best_fitness = float(fitness[best])
                self.best_candidate = candidates[best].copy()
                self.best_candidate_obs_rms = running_mean_std(obs_rms)
                self._best_unchanged_generations = 0

    def policy_from_weights(self, weights: np.ndarray) -> LinearPolicy:
        """A copy of the policy with the given flat weights (e.g. ``model.best_candidate``).

        :param weights: flat parameter vector of length ``policy.n_params``
        :return: a new policy object; the model's own policy is unchanged
        """
        policy = copy.deepcopy(self.policy)
        policy.set_flat_parameters(weights)
        return policy

    def best_candidate_policy(self) -> tuple[LinearPolicy, RunningMeanStd | None]:
        """The best candidate as a policy, with the observation statistics its fitness was measured with.

        Under ``VecNormalize`` a candidate only plays as it did in training when its observations are normalized
        with the statistics of its generation (frozen at that generation's start), not the current ones: set
        ``vec_normalize.obs_rms = obs_rms.copy()`` on the env you test it on (``ScheduledEvalCallback`` does).

        :return: a new policy with ``best_candidate``'s weights, and a copy of ``best_candidate_obs_rms``
            (None when training had no observation normalization)
        """
        if self.best_candidate is None:
            raise ValueError("no best candidate yet: it is set when the first generation of learn() ends")
        obs_rms = None if self.best_candidate_obs_rms is None else self.best_candidate_obs_rms.copy()
        return self.policy_from_weights(self.best_candidate), obs_rms
