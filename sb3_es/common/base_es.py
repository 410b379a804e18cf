"""BaseES: the SB3 ``BaseAlgorithm`` that runs an ask/tell Evolution Strategy on a policy's weights.

``learn`` runs generations as SB3's on-policy algorithms run rollouts: ``collect_generation`` asks the strategy for
candidates and rolls every candidate out on the model's VecEnv (:mod:`sb3_es.common.evaluation`) or on workers,
``train`` tells the strategy the negated training fitness and loads the new mean into the policy, ``dump_logs``
writes the logs; a generation that ends without ``tell`` is rolled back (:mod:`sb3_es.common.generation`).
``num_timesteps`` counts environment steps and callbacks get ``on_step`` once per VecEnv step, as with PPO. The
other concerns are mixins in the modules named for them: the model file (:mod:`~sb3_es.common.serialization`), the
worker pool (:mod:`~sb3_es.common.workers`), the best candidate (:mod:`~sb3_es.common.best_candidate`), non-finite
observations (:mod:`~sb3_es.common.obs_statistics`), the logs (:mod:`~sb3_es.common.training_logs`). The ES math
lives in :mod:`sb3_es.strategies`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback

from sb3_es.common.best_candidate import BestCandidateMixin
from sb3_es.common.callback_steps import CallbackSteps
from sb3_es.common.env_checks import DEFAULT_MAX_EPISODE_STEPS, episode_step_bound
from sb3_es.common.evaluation import check_vec_env, evaluate_candidates
from sb3_es.common.generation import Generation, GenerationGuardMixin, GenerationStart
from sb3_es.common.hyperparameters import (
    accept_renamed_keywords,
    check_hyperparameters,
    check_restart_regime,
    checked_max_episode_steps,
    renamed_attribute,
    strategy_restart_options,
    warn_population_and_workers,
    warn_unusual_hyperparameters,
)
from sb3_es.common.lifecycle import deferred_interrupt, sigterm_as_interrupt
from sb3_es.common.obs_statistics import NonFiniteObsMixin, obs_statistics_snapshot, update_obs_statistics
from sb3_es.common.sb3_compat import count_episodes, setup_learn_without_reset
from sb3_es.common.serialization import STRATEGY_STATE_FILE, ESFileMixin
from sb3_es.common.training_logs import GenerationEpisodes, TrainingLogsMixin
from sb3_es.common.vec_slots import ObsChain
from sb3_es.common.workers import WorkerPoolMixin
from sb3_es.policies import LinearPolicy, MlpPolicy
from sb3_es.strategies import EvolutionStrategy, RestartStrategy

SelfBaseES = TypeVar("SelfBaseES", bound="BaseES")

__all__ = ["STRATEGY_STATE_FILE", "BaseES"]


class BaseES(
    GenerationGuardMixin, ESFileMixin, WorkerPoolMixin, BestCandidateMixin, NonFiniteObsMixin, TrainingLogsMixin, BaseAlgorithm
):
    """Evolution Strategy over the weights of a :class:`~sb3_es.policies.LinearPolicy`.

    :param policy: ``"LinearPolicy"`` (the paper's), ``"MlpPolicy"`` or a policy class
    :param env: the environment to learn from (if registered in Gym, can be str)
    :param sigma0: initial step size of the search distribution (> 0)
    :param population_size: candidates per generation: an int >= 2, ``"default"`` (4 + floor(3 ln n),
        Hansen) or ``"paper"`` (min(128, max(32, floor(n/2))), the paper's lambda_def)
    :param n_eval_episodes: episodes per candidate; its fitness is their mean
    :param alive_bonus_offset: added to the reward of every step for the *training fitness only*
        (e.g. -1 on Hopper/Walker2d/Ant and -5 on Humanoid removes the healthy bonus, as in ARS and
        the paper); logged returns and evaluations use the true return
    :param fitness_reward_clip: clip the reward of every step to [-fitness_reward_clip, fitness_reward_clip] in the
        *training fitness only* (before ``alive_bonus_offset``); None (default): no clipping. The paper's code uses 1.0
        on BipedalWalker-v3, where the -100 of a fall otherwise makes standing still the optimum the ES finds;
        logged returns and evaluations use the true return (unlike VecNormalize's ``clip_reward``, a bound on the
        normalized reward). Formerly ``clip_reward``: that name is still accepted, with a ``DeprecationWarning``
    :param policy_kwargs: keyword arguments for the policy (``net_arch``, ``bias``, ...)
    :param stats_window_size: window for the rollout logging averages (episodes)
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param seed: seed for the strategy, the episodes and the environment
    :param verbose: 0 no output, 1 info messages (training logs), 2 debug
    :param device: device of the torch policy (default ``"cpu"``, as sb3-contrib's ARS: the rollouts run the policy in
        numpy on the CPU, so a GPU would only add transfers to ``predict``)
    :param n_workers: evaluate the candidates of a generation on this many workers (1: in this process)
    :param worker_backend: ``"process"`` (worker processes on this machine) or ``"ray"`` (Ray actors, on the
        cluster at ``ray_address`` or ``$RAY_ADDRESS``, else a local one)
    :param env_factory: callable returning the gymnasium env each worker builds its slots from; by default
        the training env is rebuilt from its gymnasium spec (with the wrappers the spec recorded)
    :param ray_address: address of an existing Ray cluster (overrides ``$RAY_ADDRESS``)
    :param ray_processes_per_actor: with ``worker_backend="ray"``, worker processes per Ray actor: 1 (default) runs
        one actor per worker; k > 1 runs ``n_workers / k`` actors of k CPUs each (set k to the CPUs of a node),
        so the driver sends one request per actor instead of one per worker (docs/scaling.md). The results do
        not depend on it. ``n_workers``, ``worker_backend``, ``env_factory``, ``ray_address`` and
        ``ray_processes_per_actor`` are runtime settings: ``save`` does not store them; pass them to ``load`` again
    :param restart_regime: None (one run, the paper's setting), ``"ipop"`` (restart with a doubled population
        when a run stagnates, Auger & Hansen 2005) or ``"bipop"`` (Hansen 2009), see
        :class:`~sb3_es.strategies.RestartStrategy` (whose ``restarts`` counts the restarts so far). Formerly
        ``restarts``: that name is still accepted, with a ``DeprecationWarning``
    :param restart_kwargs: options of the restarts (``restart_from``, ``max_restarts``,
        ``stagnation_generations``, ... see :data:`~sb3_es.strategies.RESTART_OPTIONS`), with ``target_return``
        (no restart once a candidate's training fitness reached it, e.g. 500 on CartPole) in place of the
        strategy's ``target_fitness``; only with ``restart_regime``
    :param reevaluate_best_after: re-evaluate the best candidate (``n_eval_episodes`` episodes, with the candidates of
        a generation) when no generation has replaced it for more than this many generations, and keep the new
        fitness in its place (:mod:`~sb3_es.common.best_candidate`); the paper's code uses 5. None (default): never.
        It changes only which candidate is the best, not the search (its episodes have their own seeds and stay out
        of the VecNormalize statistics); its steps count in ``num_timesteps``
    :param max_episode_steps: truncate every episode after this many steps (as a TimeLimit would), in addition
        to the env's own TimeLimit; None (default): the env's TimeLimit, and for an env without one
        ``DEFAULT_MAX_EPISODE_STEPS`` (100000) with a warning, so that ``learn`` always returns
    :param _init_setup_model: whether or not to build the model on creation
    """

    policy_aliases: ClassVar[dict[str, type[LinearPolicy]]] = {"LinearPolicy": LinearPolicy, "MlpPolicy": MlpPolicy}
    #: the numpy strategy class, set by each algorithm
    strategy_class: ClassVar[type[EvolutionStrategy]]
    policy: LinearPolicy
    strategy: EvolutionStrategy | RestartStrategy
    restarts = renamed_attribute("restarts")
    clip_reward = renamed_attribute("clip_reward")

    @accept_renamed_keywords
    def __init__(
        self,
        policy: str | type[LinearPolicy],
        env: GymEnv | str | None,
        sigma0: float = 0.1,
        population_size: int | str = "default",
        n_eval_episodes: int = 1,
        alive_bonus_offset: float = 0.0,
        fitness_reward_clip: float | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        seed: int | None = None,
        verbose: int = 0,
        device: th.device | str = "cpu",
        n_workers: int = 1,
        worker_backend: str = "process",
        env_factory: Callable[[], gym.Env] | None = None,
        ray_address: str | None = None,
        ray_processes_per_actor: int = 1,
        restart_regime: str | None = None,
        restart_kwargs: dict[str, Any] | None = None,
        max_episode_steps: int | None = None,
        reevaluate_best_after: int | None = None,
        _init_setup_model: bool = True,
    ) -> None:
        # check cheap hyperparameters before any environment is built
        check_hyperparameters(
            sigma0=sigma0,
            population_size=population_size,
            n_eval_episodes=n_eval_episodes,
            alive_bonus_offset=alive_bonus_offset,
            fitness_reward_clip=fitness_reward_clip,
            n_workers=n_workers,
            worker_backend=worker_backend,
            ray_processes_per_actor=ray_processes_per_actor,
            env_factory=env_factory,
            reevaluate_best_after=reevaluate_best_after,
        )
        check_restart_regime(restart_regime, restart_kwargs)
        warn_unusual_hyperparameters(sigma0, n_eval_episodes)
        max_episode_steps = checked_max_episode_steps(max_episode_steps)
        super().__init__(
            policy=policy,
            env=env,
            learning_rate=0.0,  # unused: ES has no gradient step
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
        )
        self.sigma0 = float(sigma0)
        self.population_size = population_size
        self.n_eval_episodes = int(n_eval_episodes)
        self.alive_bonus_offset = float(alive_bonus_offset)
        self.fitness_reward_clip = None if fitness_reward_clip is None else float(fitness_reward_clip)
        self.n_workers = int(n_workers)
        self.worker_backend = worker_backend
        self.env_factory = env_factory
        self.ray_address = ray_address
        self.ray_processes_per_actor = ray_processes_per_actor
        self.restart_regime = restart_regime
        self.restart_kwargs = dict(restart_kwargs or {})
        self.max_episode_steps = max_episode_steps
        self.reevaluate_best_after = None if reevaluate_best_after is None else int(reevaluate_best_after)
        self._best_unchanged_generations = 0
        self.n_best_reevaluations = 0
        self._reevaluation_entropy: int | None = None
        #: episodes (cumulative) with a non-finite observation: kept out of VecNormalize, their candidate ranks worst
        self.n_non_finite_obs_episodes = 0
        self._episode_bound = DEFAULT_MAX_EPISODE_STEPS
        self._worker_pool: Any = None
        self.best_candidate: np.ndarray | None = None
        self.best_fitness = -math.inf
        #: the VecNormalize observation statistics the best candidate's fitness was measured with (those frozen
        #: at the start of its generation); None without observation normalization
        self.best_candidate_obs_rms: RunningMeanStd | None = None
        self._last_fitness: np.ndarray | None = None
        self._generation_start: GenerationStart | None = None
        self._pending_episodes = GenerationEpisodes()  # Monitor episodes and successes of the running generation
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ setup
    def _setup_model(self) -> None:
        if self.env is not None:
            check_vec_env(self.env)
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(self.observation_space, self.action_space, **self.policy_kwargs)
        self.policy = self.policy.to(self.device)
        strategy_seed, episode_seed, reevaluation_seed = np.random.SeedSequence(self.seed).spawn(3)
        strategy_args = (self.policy.n_params, self.sigma0)
        strategy_kwargs = dict(
            population_size=self.population_size,
            mean0=self.policy.get_flat_parameters(),
            seed=int(strategy_seed.generate_state(1)[0]),
        )
        options = self._strategy_options()
        if self.restart_regime is None:
            self.strategy = self.strategy_class(*strategy_args, **strategy_kwargs, **options)  # type: ignore[arg-type]
        else:  # the first run is the strategy above; RestartStrategy replaces it when it stagnates
            self.strategy = RestartStrategy(
                self.strategy_class, *strategy_args, **strategy_kwargs, regime=self.restart_regime,
                **strategy_restart_options(self.restart_kwargs), strategy_options=options,
            )
        self._episode_rng = np.random.default_rng(episode_seed)
        if self._reevaluation_entropy is None:  # kept from the file when loading
            self._reevaluation_entropy = int(reevaluation_seed.generate_state(1)[0])
        warn_population_and_workers(self.strategy.population_size, self.n_workers, self.restart_regime, self.worker_backend)

    def _strategy_options(self) -> dict[str, Any]:
        """Keywords for ``strategy_class`` besides the ES parameters (none here; see :class:`~sb3_es.CMAES`)."""
        return {}

    # ------------------------------------------------------------------ training loop
    def learn(
        self: SelfBaseES,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfBaseES:
        """Run whole generations until ``total_timesteps`` environment steps have been taken.

        A generation that does not finish (a callback stops training, an exception, KeyboardInterrupt)
        is dropped entirely: the strategy, the episode seeds and ``num_timesteps`` are as before it.
        SIGTERM (a cluster's preemption) stops training like Ctrl-C: ``learn`` raises KeyboardInterrupt with the
        model in a state that ``save`` keeps (a second SIGTERM terminates the process at once).

        :param total_timesteps: environment steps to train for (the last generation is completed)
        :param callback: callback(s) called at every VecEnv step
        :param log_interval: dump the logs every ``log_interval`` generations (1, as sb3-contrib's ARS per iteration)
        :param tb_log_name: name of the run for TensorBoard logging (default: the class name, e.g. ``CSAES``)
        :param reset_num_timesteps: whether to reset the current timestep count
        :param progress_bar: display a progress bar using tqdm and rich
        :return: the trained model
        """
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, type(self).__name__ if tb_log_name is None else tb_log_name,
            progress_bar,
        )  # fmt: skip
        callback.on_training_start(locals(), globals())
        assert self.env is not None, "You must set the environment before calling learn()"
        self._episode_bound = self._episode_step_bound()
        try:
            with sigterm_as_interrupt():
                while self.num_timesteps < total_timesteps:
                    with self._generation_guard():  # a generation that ends without tell is rolled back
                        generation = self.collect_generation(callback)
                        if not generation.dropped:
                            self.train(generation)
                    if generation.stopped:
                        break
                    self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
                    if log_interval is not None and log_interval > 0 and self.strategy.generation % log_interval == 0:
                        self.dump_logs()
        finally:  # also on errors and KeyboardInterrupt: no worker outlives learn()
            self.close_workers()
        callback.on_training_end()
        return self

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        """SB3's ``_setup_learn`` without its ``env.reset()``: every task resets its slot with its own seed,
        and an unseeded reset would feed VecNormalize ``n_envs`` observations no training step saw
        (:func:`~sb3_es.common.sb3_compat.setup_learn_without_reset`)."""
        return setup_learn_without_reset(self, total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)

    def _episode_step_bound(self) -> int:
        """Steps after which an episode is truncated (:func:`~sb3_es.common.env_checks.episode_step_bound`)."""
        assert self.env is not None
        return episode_step_bound(self.env, self.max_episode_steps, type(self).__name__)

    def collect_generation(self, callback: BaseCallback) -> Generation:
        """Ask the strategy for a generation's candidates and roll each out (``n_eval_episodes`` seeded episodes).

        Every candidate is normalized with the observation statistics frozen at the generation's start. ``on_step``
        comes once per ``n_envs`` environment steps (:mod:`sb3_es.common.callback_steps`), live in-process, replayed
        after the generation with workers. A stop before the generation's last callback step drops the generation
        (``learn`` then rolls it back: the strategy stays at the last update), in-process and with workers alike.

        :param callback: the callback of ``learn``
        :return: the candidates and their rollouts, for :meth:`train` (unless dropped)
        """
        assert self.env is not None
        candidates, plan = self._ask_for_workers() if self.n_workers > 1 else (self.strategy.ask(), None)
        task_seeds = self._episode_rng.integers(0, 2**31 - 1, size=(len(candidates), self.n_eval_episodes))
        reevaluate = self._best_reevaluation_due()
        if reevaluate:  # one more row, after the candidates (its weights are sent: no sampling plan)
            candidates, plan = np.vstack([candidates, self.best_candidate]), None
            task_seeds = np.vstack([task_seeds, self._reevaluation_seeds()])
        vec_normalize = self.get_vec_normalize_env()
        obs_rms = obs_statistics_snapshot(vec_normalize)  # frozen for the whole generation
        callback.on_rollout_start()
        chain = ObsChain(self.env)
        steps = CallbackSteps(self, callback, self.env.num_envs, chain.monitors, self._pending_episodes)
        if self.n_workers > 1:
            result = self._evaluate_on_workers(candidates, task_seeds, obs_rms, steps, plan)
        else:
            result = evaluate_candidates(
                self.env, self.policy, candidates, task_seeds, steps.vec_step, max_episode_steps=self._episode_bound,
                fitness_reward_clip=self.fitness_reward_clip,
            )  # fmt: skip
            steps.finish(result.completed)
        callback.on_rollout_end()
        non_finite = None if steps.dropped else self._drop_non_finite_obs(result)
        return Generation(candidates, result, obs_rms, vec_normalize, non_finite, steps.dropped, steps.stopped, reevaluate)

    def train(self, generation: Generation) -> None:
        """Tell the strategy a collected generation, then merge its observations into the VecNormalize statistics.

        The two happen together: Ctrl-C inside ``tell`` would leave a half-updated strategy, and between the two a
        dropped generation whose observations stay in the statistics (``tell`` ranks with the frozen ``obs_rms``, so
        the statistics may follow it; an error in ``tell`` merges nothing).

        :param generation: a generation from :meth:`collect_generation` that was not dropped
        """
        with deferred_interrupt():
            self._tell(generation)
            update_obs_statistics(generation.vec_normalize, generation.statistics_result())

    def _tell(self, generation: Generation) -> None:
        """The strategy's update with the generation's fitness; the best candidate, the policy (the new mean), the
        episode buffers and the fitness logged next follow."""
        candidates, result = generation.candidates, generation.result
        fitness = result.fitness(self.alive_bonus_offset)
        if generation.non_finite_obs is not None:
            fitness = np.where(generation.non_finite_obs, np.nan, fitness)  # ranked worst by the strategy
        reevaluated = None
        if generation.reevaluated_best:  # the last row is the best candidate's re-evaluation
            candidates, fitness, reevaluated = candidates[:-1], fitness[:-1], float(fitness[-1])
        self.strategy.tell(candidates, -fitness)  # strategies minimize; non-finite fitness ranks worst
        self._update_best_candidate(candidates, fitness, generation.obs_rms, reevaluated)
        self.policy.set_flat_parameters(self.strategy.mean)
        self._pending_episodes.flush_into(self.ep_info_buffer, self.ep_success_buffer, result)  # type: ignore[arg-type]
        count_episodes(self, result.returns.size)
        self._last_fitness = fitness
