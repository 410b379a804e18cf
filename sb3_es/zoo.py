"""rl-zoo3 integration: algorithms, optuna samplers and default YAML configs for our zoo keys.

After ``pip install sb3-es`` the startup hook (``sb3_es_startup``) calls :func:`patch_module` as
soon as rl-zoo3 loads, so ``python -m rl_zoo3.train --algo csa_es --env CartPole-v1`` works with
no extra flag. :func:`register` does the same explicitly (``python -m sb3_es.train`` uses it).
"""

from __future__ import annotations

import functools
import importlib
import inspect
from pathlib import Path
from typing import Any

from sb3_es.cma_es import CMAES
from sb3_es.common.base_es import BaseES
from sb3_es.csa_es import CSAES
from sb3_es.sep_cma_es import SepCMAES

#: zoo key -> algorithm; the key is also the module, YAML file and docs page name
ZOO_ALGOS: dict[str, type[BaseES]] = {"csa_es": CSAES, "sep_cma_es": SepCMAES, "cma_es": CMAES}

#: population sizes offered to optuna (the paper's runs used 4 to 128)
POPULATION_SIZES = [4, 8, 16, 32, 64, 128]


def hyperparams_dir() -> Path:
    """Folder with ``csa_es.yml`` & co: inside the installed package, or the repository's ``hyperparams/``."""
    packaged = Path(__file__).parent / "hyperparams"
    return packaged if packaged.is_dir() else Path(__file__).parent.parent / "hyperparams"


def default_config(algo: str) -> str:
    """Path of the default YAML config of one of our zoo keys."""
    if algo not in ZOO_ALGOS:
        raise ValueError(f"algo must be one of {sorted(ZOO_ALGOS)}, got {algo!r}")
    return str(hyperparams_dir() / f"{algo}.yml")


def sample_es_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna sampler for the three ES: initial step size and population size.

    :param trial: optuna trial
    :param n_actions: number of actions (unused)
    :param n_envs: number of environments (unused)
    :param additional_args: rl-zoo3's extra arguments (unused)
    :return: hyperparameters for the algorithm's constructor
    """
    sigma0 = trial.suggest_float("sigma0", 1e-3, 1.0, log=True)
    population_size = trial.suggest_categorical("population_size", POPULATION_SIZES)
    return {"sigma0": sigma0, "population_size": population_size}


def convert_es_params(params: dict[str, Any]) -> dict[str, Any]:
    """rl-zoo3 converter from a trial's params to hyperparameters (the same names here)."""
    return dict(params)


def _patch_utils(module: Any) -> None:
    module.ALGOS.update(ZOO_ALGOS)


def _patch_hyperparams_opt(module: Any) -> None:
    for key in ZOO_ALGOS:
        module.HYPERPARAMS_SAMPLER.setdefault(key, sample_es_params)
        module.HYPERPARAMS_CONVERTER.setdefault(key, convert_es_params)


def _patch_exp_manager(module: Any) -> None:
    manager = module.ExperimentManager
    if getattr(manager.__init__, "_sb3_es_patched", False):
        return
    original = manager.__init__
    signature = inspect.signature(original)

    @functools.wraps(original)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        original(self, *args, **kwargs)
        bound = signature.bind(self, *args, **kwargs)
        if self.algo in ZOO_ALGOS and bound.arguments.get("config") is None:
            self.config = default_config(self.algo)  # our YAML for our algos; -conf still overrides

    original_preprocess = manager._preprocess_hyperparams

    @functools.wraps(original_preprocess)
    def _preprocess_hyperparams(self: Any, hyperparams: dict[str, Any]) -> Any:
        result = original_preprocess(self, hyperparams)
        if self.algo in ZOO_ALGOS:
            share_env_kwargs(self)
        return result

    __init__._sb3_es_patched = True  # type: ignore[attr-defined]
    manager.__init__ = __init__
    manager._preprocess_hyperparams = _preprocess_hyperparams


def share_env_kwargs(manager: Any) -> None:
    """Give the eval env, and the saved ``args.yml``, the env kwargs the training env is built with.

    rl-zoo3 takes the eval env's kwargs from ``--eval-env-kwargs``, else ``--env-kwargs``, and never
    from the YAML's ``env_kwargs`` (our Atari entries set ``obs_type: ram``), so the eval env of
    ``rl_zoo3.train --env ALE/Pong-v5`` got pixels and ``RamScaleWrapper`` refused them; ``enjoy``,
    ``record_video`` and ``push_to_hub`` read the kwargs from ``args.yml``, which had none either.

    :param manager: an ``rl_zoo3.exp_manager.ExperimentManager`` after ``_preprocess_hyperparams``
    """
    if manager._eval_env_kwargs_args is None:
        manager.eval_env_kwargs = manager.env_kwargs
    args = getattr(manager, "args", None)
    if manager.env_kwargs and args is not None and getattr(args, "env_kwargs", None) is None:
        args.env_kwargs = dict(manager.env_kwargs)


_PATCHES = {
    "rl_zoo3.utils": _patch_utils,
    "rl_zoo3.hyperparams_opt": _patch_hyperparams_opt,
    "rl_zoo3.exp_manager": _patch_exp_manager,
}


def fixed_code(loader: Any, name: str) -> Any:
    """Code of ``rl_zoo3.benchmark`` with ``python enjoy.py`` replaced by ``sys.executable -m rl_zoo3.enjoy``.

    Upstream runs ``python enjoy.py`` from the working folder, which exists only in a checkout of
    the rl-zoo3 repository; with a pip-installed zoo every evaluation fails without this.

    :param loader: the module's real loader (gives the source and file name)
    :param name: module name
    :return: a code object (the unmodified code if upstream changed that line)
    """
    source = loader.get_source(name)
    fixed = source.replace('["python", "enjoy.py",', '[__import__("sys").executable, "-m", "rl_zoo3.enjoy",')
    return compile(fixed, loader.get_filename(name), "exec")


def patch_module(name: str) -> None:
    """Patch one loaded rl-zoo3 module (idempotent).

    :param name: ``rl_zoo3.utils``, ``rl_zoo3.hyperparams_opt`` or ``rl_zoo3.exp_manager``
    """
    import sys

    module = sys.modules[name]
    _PATCHES[name](module)


def register() -> None:
    """Explicitly import rl-zoo3 and register sb3-es in it (idempotent); needs ``sb3-es[zoo]``."""
    for name, patch in _PATCHES.items():
        patch(importlib.import_module(name))
