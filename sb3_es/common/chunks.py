"""What travels between the model and its workers per generation: chunks of candidates, and their results.

A generation's candidates are cut into contiguous chunks (:func:`split_into_chunks`), one evaluation request each,
and the chunks' results are joined in chunk (= task) order (:func:`merge_results`), so that the result does not
depend on the number of workers or the backend.

A request carries its chunk's candidates in one of two forms (:func:`chunk_requests`):

* ``("evaluate", (weights, task_seeds, obs_rms))``: the weights, lambda / W x n float64 per worker (any strategy);
* ``("evaluate_segment", (plan, segment, task_seeds, obs_rms))``: a
  :class:`~sb3_es.strategies.sampling.SamplingPlan` from which the worker rebuilds the same weights, bit for bit:
  the mean, sigma and (sep-CMA-ES) sqrt(diag C), O(n) whatever lambda, plus one generator state per chunk. With
  CSA-ES and sep-CMA-ES the model asks the strategy for the plan whose segments are these chunks
  (:meth:`~sb3_es.strategies.base.EvolutionStrategy.ask_with_plan`) when :data:`SEND_SAMPLING_PLANS` is True.

The process pool sends each worker its segment of the plan (O(n) per worker); the Ray pool puts the plan into the
object store once per generation and sends each actor its segment's index (O(n) per node).
"""

from __future__ import annotations

import pickle
from typing import Any

import cloudpickle
import numpy as np

from sb3_es.common.evaluation import RolloutResult
from sb3_es.strategies.sampling import SamplingPlan

#: chunks per worker and generation: several, handed out as workers finish, so that a worker that
#: drew long episodes does not hold the generation up while the other one idles
CHUNKS_PER_WORKER = 1
#: send CSA-ES and sep-CMA-ES candidates to the workers as a sampling plan (O(n) per worker) instead of their
#: weights (O(lambda n / W)); the result is the same either way (False: measure the difference)
SEND_SAMPLING_PLANS = True


def split_into_chunks(n_candidates: int, n_workers: int) -> list[np.ndarray]:
    """Contiguous index ranges of the candidates, ``CHUNKS_PER_WORKER`` per worker (fewer if there are fewer candidates).

    :param n_candidates: candidates in the generation
    :param n_workers: workers to share them
    """
    n_chunks = min(n_candidates, n_workers * CHUNKS_PER_WORKER)
    return [c for c in np.array_split(np.arange(n_candidates), n_chunks) if len(c)]


def chunk_starts(n_candidates: int, n_workers: int) -> list[int]:
    """The first candidate of every chunk of :func:`split_into_chunks` (the segments of a sampling plan).

    :param n_candidates: candidates in the generation
    :param n_workers: workers to share them
    """
    return [int(c[0]) for c in split_into_chunks(n_candidates, n_workers)]


def check_plan(plan: SamplingPlan, chunks: list[np.ndarray]) -> None:
    """Raise a ValueError unless the plan's segments are exactly these chunks.

    :param plan: the generation's sampling plan
    :param chunks: the chunks of :func:`split_into_chunks`
    """
    bounds = (*[int(c[0]) for c in chunks], int(chunks[-1][-1]) + 1)
    if plan.bounds != bounds:
        raise ValueError(f"the sampling plan's segments {plan.bounds} are not the pool's chunks {bounds}")


def chunk_requests(
    chunks: list[np.ndarray], candidates: np.ndarray, task_seeds: np.ndarray, obs_rms: tuple | None, plan: SamplingPlan | None
) -> list[tuple[str, tuple]]:
    """One request per chunk, (method of :class:`~sb3_es.common.workers.WorkerState`, arguments), for a worker
    that gets everything in the request (the process pool).

    :param chunks: the chunks of :func:`split_into_chunks`
    :param candidates: the candidates' flat weights, one row each
    :param task_seeds: the seed of every episode, one row per candidate
    :param obs_rms: the observation statistics frozen for the generation (None without normalization)
    :param plan: the generation's sampling plan, whose segments are the chunks (None: send the weights)
    """
    if plan is None:
        return [weights_request(candidates[c], task_seeds[c], obs_rms) for c in chunks]
    check_plan(plan, chunks)
    return [segment_request(plan, i, task_seeds[c], obs_rms) for i, c in enumerate(chunks)]


def weights_request(weights: np.ndarray, task_seeds: np.ndarray, obs_rms: tuple | None) -> tuple[str, tuple]:
    """The request of a chunk sent as its candidates' weights.

    :param weights: the chunk's candidates, one row each
    :param task_seeds: the seed of every episode, one row per candidate of the chunk
    :param obs_rms: the observation statistics frozen for the generation (None without normalization)
    """
    return "evaluate", (weights, task_seeds, obs_rms)


def segment_request(plan: SamplingPlan, segment: int, task_seeds: np.ndarray, obs_rms: tuple | None) -> tuple[str, tuple]:
    """The request of a chunk sent as its segment of the generation's sampling plan (that segment alone: O(n)).

    :param plan: the generation's sampling plan
    :param segment: the chunk's segment index
    :param task_seeds: the seed of every episode, one row per candidate of the chunk
    :param obs_rms: the observation statistics frozen for the generation (None without normalization)
    """
    return "evaluate_segment", (plan.segment(segment), 0, task_seeds, obs_rms)


def payload_bytes(obj: Any) -> int:
    """Bytes of ``obj`` pickled (protocol 5, cloudpickle), counted without copying its arrays' data.

    :param obj: what is sent
    """
    buffers: list[pickle.PickleBuffer] = []
    head = cloudpickle.dumps(obj, protocol=5, buffer_callback=buffers.append)
    return len(head) + sum(buffer.raw().nbytes for buffer in buffers)


def merge_results(parts: list[tuple]) -> RolloutResult:
    """One :class:`RolloutResult` from the chunks' results, in chunk (= task) order.

    :param parts: per chunk, :meth:`~sb3_es.common.workers.WorkerState.evaluate`'s tuple
    """
    returns = np.concatenate([p[0] for p in parts])
    lengths = np.concatenate([p[1] for p in parts])
    moments = None
    if parts[0][2] is not None:
        moments = tuple(np.concatenate([p[2][i] for p in parts]) for i in range(3))
    first_obs = np.concatenate([p[3] for p in parts])
    final_infos = [info for p in parts for info in p[4]]
    clipped = None if parts[0][5] is None else np.concatenate([p[5] for p in parts])
    return RolloutResult(returns, lengths, moments, first_obs=first_obs, final_infos=final_infos, clipped_returns=clipped)  # type: ignore[arg-type]
