"""rl-zoo3 integration: algorithms, optuna samplers and default YAML configs for our zoo keys.

After ``pip install sb3-es`` the startup hook (``sb3_es_startup``) calls :func:`patch_module` as
soon as rl-zoo3 loads, so ``python -m rl_zoo3.train --algo csa_es --env CartPole-v1`` works with
no extra flag. :func:`register` does the same explicitly (``python -m sb3_es.train`` uses it).
"""

from __future__ import annotations

import functools
import importlib
import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sb3_es.cma_es import CMAES
from sb3_es.common.base_es import BaseES
from sb3_es.common.hyperparameters import rename_deprecated_keywords
from sb3_es.csa_es import CSAES
from sb3_es.sep_cma_es import SepCMAES
from sb3_es.strategies import RESTART_FROM, RESTART_REGIMES

#: zoo key -> algorithm; the key is also the module, YAML file and docs page name
ZOO_ALGOS: dict[str, type[BaseES]] = {"csa_es": CSAES, "sep_cma_es": SepCMAES, "cma_es": CMAES}

#: population sizes offered to optuna (the paper's runs used 4 to 128)
POPULATION_SIZES = [4, 8, 16, 32, 64, 128]

#: restart regimes offered to optuna ("none": one run, the paper's setting)
RESTART_CHOICES = ["none", *RESTART_REGIMES]


def hyperparams_dir() -> Path:
    """Folder with ``csa_es.yml`` & co: inside the installed package, or the repository's ``hyperparams/``."""
    packaged = Path(__file__).parent / "hyperparams"
    return packaged if packaged.is_dir() else Path(__file__).parent.parent / "hyperparams"


def default_config(algo: str) -> str:
    """Path of the default YAML config of one of our zoo keys.

    :param algo: a key of :data:`ZOO_ALGOS` (``"csa_es"``, ``"sep_cma_es"`` or ``"cma_es"``)
    """
    if algo not in ZOO_ALGOS:
        raise ValueError(f"algo must be one of {sorted(ZOO_ALGOS)}, got {algo!r}")
    return str(hyperparams_dir() / f"{algo}.yml")


def sample_es_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna sampler for the three ES: initial step size, population size and restart regime.

    ``restart_regime`` is one of :data:`RESTART_CHOICES`; with a regime, ``restart_from`` is sampled too.

    :param trial: optuna trial
    :param n_actions: number of actions (unused)
    :param n_envs: number of environments (unused)
    :param additional_args: rl-zoo3's extra arguments (unused)
    :return: hyperparameters for the algorithm's constructor
    """
    params = {
        "sigma0": trial.suggest_float("sigma0", 1e-3, 1.0, log=True),
        "population_size": trial.suggest_categorical("population_size", POPULATION_SIZES),
        "restart_regime": trial.suggest_categorical("restart_regime", RESTART_CHOICES),
    }
    if params["restart_regime"] != "none":
        params["restart_from"] = trial.suggest_categorical("restart_from", list(RESTART_FROM))
    return convert_es_params(params)


def convert_es_params(params: dict[str, Any]) -> dict[str, Any]:
    """rl-zoo3 converter from a trial's params to hyperparameters.

    ``restart_regime="none"`` becomes None, ``restart_from`` goes into ``restart_kwargs``; the rest keeps its name.
    A trial stored by an older sb3-es has ``restarts`` in place of ``restart_regime``: it is renamed, with a
    ``DeprecationWarning``.

    :param params: the trial's params, as :func:`sample_es_params` suggests them (left unchanged)
    :return: hyperparameters for the algorithm's constructor
    """
    hyperparams = rename_deprecated_keywords(params, "the optuna trial's params")
    restart_regime = hyperparams.pop("restart_regime", "none")
    restart_from = hyperparams.pop("restart_from", None)
    if restart_regime not in (None, "none"):
        hyperparams["restart_regime"] = restart_regime
        if restart_from is not None:
            hyperparams["restart_kwargs"] = {"restart_from": restart_from}
    return hyperparams


def _require(module: Any, *names: str) -> list[Any]:
    """The attributes ``names`` of an rl-zoo3 module, or an AttributeError saying which one is missing."""
    missing = [name for name in names if not hasattr(module, name)]
    if missing:
        raise AttributeError(f"{module.__name__} has no {', '.join(missing)} (an rl-zoo3 version sb3-es does not support)")
    return [getattr(module, name) for name in names]


# Every patch checks all it needs before changing anything and returns how to take itself back.
def _patch_utils(module: Any) -> Callable[[], None]:
    (algos,) = _require(module, "ALGOS")
    previous = {key: algos[key] for key in ZOO_ALGOS if key in algos}
    algos.update(ZOO_ALGOS)

    def undo() -> None:
        for key in ZOO_ALGOS:
            algos.pop(key, None)
        algos.update(previous)

    return undo


def _patch_hyperparams_opt(module: Any) -> Callable[[], None]:
    (samplers,) = _require(module, "HYPERPARAMS_SAMPLER")
    # rl-zoo3 >= 2.6 also converts a stored trial's params (--trial-id) with HYPERPARAMS_CONVERTER; 2.4 and 2.5 have none
    converters = getattr(module, "HYPERPARAMS_CONVERTER", None)
    tables = [(samplers, sample_es_params)] + ([(converters, convert_es_params)] if converters is not None else [])
    added = [(table, key) for table, _ in tables for key in ZOO_ALGOS if key not in table]
    for table, function in tables:
        for key in ZOO_ALGOS:
            table.setdefault(key, function)

    def undo() -> None:
        for table, key in added:
            table.pop(key, None)

    return undo


def _patch_exp_manager(module: Any) -> Callable[[], None]:
    (manager,) = _require(module, "ExperimentManager")
    original = manager.__init__
    if getattr(original, "_sb3_es_patched", False):
        return lambda: None
    (original_preprocess,) = _require(manager, "_preprocess_hyperparams")
    signature = inspect.signature(original)

    @functools.wraps(original)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        original(self, *args, **kwargs)
        bound = signature.bind(self, *args, **kwargs)
        # rl-zoo3 >= 2.8 keeps the --eval-env-kwargs value as _eval_env_kwargs_args; older releases do not
        self._sb3_es_eval_env_kwargs = bound.arguments.get("eval_env_kwargs")
        if self.algo in ZOO_ALGOS and bound.arguments.get("config") is None:
            self.config = default_config(self.algo)  # our YAML for our algos; -conf still overrides

    @functools.wraps(original_preprocess)
    def _preprocess_hyperparams(self: Any, hyperparams: dict[str, Any]) -> Any:
        if self.algo in ZOO_ALGOS:  # before -optimize merges the sampled hyperparameters (new names) into them
            hyperparams = rename_deprecated_keywords(hyperparams, f"the {self.algo} hyperparameters (YAML or -params)")
        result = original_preprocess(self, hyperparams)
        if self.algo in ZOO_ALGOS:
            share_env_kwargs(self)
        return result

    __init__._sb3_es_patched = True  # type: ignore[attr-defined]
    manager.__init__ = __init__
    manager._preprocess_hyperparams = _preprocess_hyperparams

    def undo() -> None:
        manager.__init__ = original
        manager._preprocess_hyperparams = original_preprocess

    return undo


def share_env_kwargs(manager: Any) -> None:
    """Give the eval env, and the saved ``args.yml``, the env kwargs the training env is built with.

    rl-zoo3 takes the eval env's kwargs from ``--eval-env-kwargs``, else ``--env-kwargs``, and never
    from the YAML's ``env_kwargs`` (our Atari entries set ``obs_type: ram``), so the eval env of
    ``rl_zoo3.train --env ALE/Pong-v5`` got pixels and ``RamScaleWrapper`` refused them; ``enjoy``,
    ``record_video`` and ``push_to_hub`` read the kwargs from ``args.yml``, which had none either.

    :param manager: an ``rl_zoo3.exp_manager.ExperimentManager`` after ``_preprocess_hyperparams``
    """
    given = getattr(manager, "_eval_env_kwargs_args", getattr(manager, "_sb3_es_eval_env_kwargs", None))
    if given is None:
        manager.eval_env_kwargs = manager.env_kwargs
    args = getattr(manager, "args", None)
    if manager.env_kwargs and args is not None and getattr(args, "env_kwargs", None) is None:
        args.env_kwargs = dict(manager.env_kwargs)


_PATCHES = {
    "rl_zoo3.utils": _patch_utils,
    "rl_zoo3.hyperparams_opt": _patch_hyperparams_opt,
    "rl_zoo3.exp_manager": _patch_exp_manager,
}

#: how to take back the patches applied so far (newest last)
_APPLIED: list[Callable[[], None]] = []


#: the line of ``rl_zoo3.push_to_hub`` before which :func:`sb3_es_model_card` wraps ``generate_model_card``
_SCRIPT_MAIN = '\nif __name__ == "__main__":\n'
#: its import of a function that huggingface_sb3 >= 3.1 (sb3-team-hf-integration) renamed, see :func:`hub_metadata`
_METADATA_IMPORT = "from huggingface_sb3.push_to_hub import _evaluate_agent, _generate_replay, generate_metadata\n"


def _fix_benchmark(source: str) -> str:
    return source.replace('["python", "enjoy.py",', '[__import__("sys").executable, "-m", "rl_zoo3.enjoy",')


def _fix_record_training(source: str) -> str:
    command = '"-m", "rl_zoo3.record_video",'
    return source.replace(f'["python", {command}', f'[__import__("sys").executable, {command}')


def _fix_push_to_hub(source: str) -> str:
    # line numbers stay those of the file: the two statements replace an import line and a blank line
    source = source.replace(
        _METADATA_IMPORT,
        "from huggingface_sb3.push_to_hub import _evaluate_agent, _generate_replay; "
        'generate_metadata = __import__("sb3_es.zoo", fromlist=["zoo"]).hub_metadata\n',
    )
    head, main, tail = source.rpartition("\n" + _SCRIPT_MAIN)
    if not main or "def generate_model_card(" not in head:
        return source
    wrap = '\ngenerate_model_card = __import__("sb3_es.zoo", fromlist=["zoo"]).sb3_es_model_card(generate_model_card)'
    return head + wrap + main[1:] + tail


_SOURCE_FIXES = {
    "rl_zoo3.benchmark": _fix_benchmark,
    "rl_zoo3.record_training": _fix_record_training,
    "rl_zoo3.push_to_hub": _fix_push_to_hub,
}


def fixed_code(loader: Any, name: str) -> Any:
    """Code of an rl-zoo3 script module with the fixes it needs for our algorithms.

    - ``rl_zoo3.benchmark`` runs ``python enjoy.py`` from the working folder, a file that exists only
      in a checkout of the rl-zoo3 repository: it runs ``sys.executable -m rl_zoo3.enjoy`` instead.
    - ``rl_zoo3.record_training`` runs ``python -m rl_zoo3.record_video``, whichever ``python`` is first
      on ``PATH`` (none on many Linux systems, or another environment's): it uses ``sys.executable``.
    - ``rl_zoo3.push_to_hub`` imports a function that the installed ``huggingface_sb3`` may not have
      (:func:`hub_metadata` stands in), and writes a model card that says ``pip install rl_zoo3``,
      which does not provide our algorithms: :func:`sb3_es_model_card` adds ``pip install sb3-es``.

    :param loader: the module's real loader (gives the source and file name)
    :param name: module name, a key of ``_SOURCE_FIXES``
    :return: a code object (the unmodified code if upstream changed the lines we fix)
    """
    source = loader.get_source(name)
    return compile(_SOURCE_FIXES[name](source), loader.get_filename(name), "exec")


def hub_metadata(model_name: str, env_id: str, mean_reward: float, std_reward: float) -> dict[str, Any]:
    """Model card metadata (tags, evaluation result) as the dict ``rl_zoo3.push_to_hub`` expects.

    rl-zoo3 imports ``huggingface_sb3.push_to_hub.generate_metadata``, which sb3-team-hf-integration
    (the distribution of ``huggingface_sb3`` that rl-zoo3 2.9 installs) renamed to ``_generate_metadata``
    and made return a ``ModelCardData``: without this, ``rl_zoo3.push_to_hub`` does not even import.

    :param model_name: algorithm class name
    :param env_id: environment id
    :param mean_reward: mean test return
    :param std_reward: its standard deviation
    :return: metadata for ``huggingface_hub.repocard.metadata_save``
    """
    hub = importlib.import_module("huggingface_sb3.push_to_hub")  # the package's attribute is a function of that name
    if hasattr(hub, "generate_metadata"):
        return hub.generate_metadata(model_name, env_id, mean_reward, std_reward)
    return hub._generate_metadata(model_name, env_id, mean_reward, std_reward).to_dict()


def sb3_es_card(card: str, algo_name: str, algo_class_name: str) -> str:
    """The model card rl-zoo3 generated, telling readers to install sb3-es, which provides the algorithm.

    :param card: the card from ``rl_zoo3.push_to_hub.generate_model_card``
    :param algo_name: zoo key (``csa_es``, ...)
    :param algo_class_name: class name (``CSAES``, ...)
    :return: the card with the install commands replaced (or, if upstream changed them, a section added)
    """
    install = (
        f"Install sb3-es, which provides `{algo_class_name}` (`--algo {algo_name}`) and registers it with the RL Zoo,\n"
        "and the RL Zoo:\n```bash\npip install sb3-es rl_zoo3\n```\n"
    )
    upstream = "Install the RL Zoo (with SB3 and SB3-Contrib):\n```bash\npip install rl_zoo3\n```\n"
    if upstream in card:
        card = card.replace(upstream, install)
    else:
        title, _, rest = card.partition("\n## ")
        card = f"{title}\n## Install\n\n{install}\n## {rest}" if rest else f"{card}\n## Install\n\n{install}"
    return card.replace("(`pip install rl_zoo3`)", "(`pip install sb3-es rl_zoo3`)")


def sb3_es_model_card(generate: Any) -> Any:
    """Wrap ``rl_zoo3.push_to_hub.generate_model_card`` so the cards of our algorithms say ``pip install sb3-es``.

    :param generate: upstream ``generate_model_card(algo_name, algo_class_name, organization, env_id, ...)``
    :return: the same function for other algorithms; for ours, the card goes through :func:`sb3_es_card`
        and the metadata gets the tags ``sb3-es`` and ``evolution-strategies``
    """
    signature = inspect.signature(generate)

    @functools.wraps(generate)
    def generate_model_card(*args: Any, **kwargs: Any) -> tuple[str, dict[str, Any]]:
        card, metadata = generate(*args, **kwargs)
        bound = signature.bind(*args, **kwargs).arguments
        if bound.get("algo_name") in ZOO_ALGOS:
            card = sb3_es_card(card, bound["algo_name"], bound.get("algo_class_name", ""))
            tags = metadata.setdefault("tags", [])
            tags += [tag for tag in ("sb3-es", "evolution-strategies") if tag not in tags]
        return card, metadata

    return generate_model_card


def patch_module(name: str) -> None:
    """Patch one loaded rl-zoo3 module (idempotent); all or nothing.

    If the patch fails (e.g. an rl-zoo3 version without ``ALGOS``), the module is left unchanged,
    the patches of the other modules applied before are taken back (:func:`unpatch`) and the error
    is raised again.

    :param name: ``rl_zoo3.utils``, ``rl_zoo3.hyperparams_opt`` or ``rl_zoo3.exp_manager``
    """
    import sys

    module = sys.modules[name]
    try:
        undo = _PATCHES[name](module)
    except Exception:
        unpatch()
        raise
    _APPLIED.append(undo)


def unpatch() -> None:
    """Take back every patch applied by :func:`patch_module` / :func:`register`, newest first."""
    while _APPLIED:
        _APPLIED.pop()()


def register() -> None:
    """Explicitly import rl-zoo3 and register sb3-es in it (idempotent); needs ``sb3-es[zoo]``."""
    for name in _PATCHES:
        importlib.import_module(name)
        patch_module(name)
