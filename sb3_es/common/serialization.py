"""The model file: SB3's zip plus the strategy state, written atomically and checked when read.

A model file is the zip that SB3's ``BaseAlgorithm.save`` writes, plus one member,
``es_state.npz``: the strategy's arrays as raw npy entries and everything else (numbers, the
strategy's and the episode RNG's states, the format version, the saving algorithm) as one JSON
entry, no pickle. Writing goes to a temporary file first (in the target's folder, then
``os.replace``), so a failed save never damages the file that was there; a file object receives
the finished archive in one pass. :class:`ESFileMixin` gives ``BaseES`` its ``save``, ``load`` and
``set_parameters``. No ES math lives here.
"""

from __future__ import annotations

import io
import json
import os
import pathlib
import shutil
import tempfile
import uuid
import warnings
import zipfile
from collections.abc import Callable, Iterable
from typing import IO, Any, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.type_aliases import GymEnv, TensorDict

from sb3_es.common.hyperparameters import (
    RUNTIME_SETTINGS,
    check_hyperparameters,
    check_strategy_agrees,
    rename_deprecated_keywords,
)
from sb3_es.common.sb3_compat import SAVED_DATA_MEMBER, pickled_class_name

#: name of the zip member holding the strategy state next to SB3's own files
STRATEGY_STATE_FILE = "es_state.npz"
#: version of the ``es_state.npz`` layout written by this code. 2: the strategies' explicit, versioned state
#: layouts (:mod:`sb3_es.strategies.state`); the files of the development versions before it (0, 1: the
#: strategies' attribute names) are refused: no released sb3-es wrote them
FORMAT_VERSION = 2
SUPPORTED_FORMATS = (2,)
#: JSON entries every state needs besides the strategy's own keys
REQUIRED_EXTRA = ("episode_rng",)

SelfModel = TypeVar("SelfModel", bound="ESFileMixin")


def resolve_save_path(path: Any) -> Any:
    """The path SB3 would write (".zip" added when there is no suffix); a folder is refused before anything is written.

    :param path: str, ``pathlib.Path`` or a file object (returned as is)
    """
    if isinstance(path, io.IOBase):
        return path
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str, a pathlib.Path or a writable file object, got {type(path).__name__}")
    p = pathlib.Path(path)
    p = p.with_name(p.name + ".zip") if p.suffix == "" else p
    if p.is_dir():
        raise ValueError(f"Cannot save to '{p}': '{p}' is a folder. Give a file path, e.g. '{p / 'model.zip'}'")
    return p


def _resolve_load_path(path: Any) -> Any:
    """The path SB3 would read (".zip" tried when the path does not exist); file objects unchanged.

    :param path: str, ``pathlib.Path`` or a file object (returned as is)
    :return: a ``pathlib.Path`` (with ".zip" when only that exists) or the file object
    """
    if isinstance(path, io.IOBase):
        return path
    p = pathlib.Path(path)
    if not p.exists() and pathlib.Path(f"{p}.zip").exists():
        return pathlib.Path(f"{p}.zip")
    return p


def write_archive(target: Any, write_sb3: Callable[[IO[bytes]], None], state: dict[str, Any], meta: dict[str, Any]) -> None:
    """Write SB3's members (``write_sb3(file)``) and the strategy state, then publish the archive.

    :param target: a path from :func:`resolve_save_path` (replaced atomically) or a writable file object
        (receives the complete archive at its current position, in one pass)
    :param write_sb3: writes SB3's zip into the given binary file object
    :param state: the strategy's ``get_state()``
    :param meta: further JSON values stored next to the strategy's (format version, RNG states, ...)
    """
    if isinstance(target, io.IOBase):
        if not target.writable():
            raise ValueError(f"Expected a writable file object, got {target!r}")
        with tempfile.TemporaryFile() as tmp:
            _fill(tmp, write_sb3, state, meta)
            tmp.seek(0)
            shutil.copyfileobj(tmp, target)
        return
    target = pathlib.Path(target)
    if not target.parent.exists():
        warnings.warn(f"Path '{target.parent}' does not exist. Will create it.", stacklevel=3)
        target.parent.mkdir(parents=True, exist_ok=True)
    tmp_path = target.with_name(f".{target.name}.{uuid.uuid4().hex[:12]}.tmp")
    # O_EXCL: never follow or reuse an existing file; mode 0o666 & ~umask, as a plain open() would give
    fd = os.open(tmp_path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "w+b") as f:
            _fill(f, write_sb3, state, meta)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp_path, target)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def _fill(f: IO[bytes], write_sb3: Callable[[IO[bytes]], None], state: dict[str, Any], meta: dict[str, Any]) -> None:
    write_sb3(f)
    f.seek(0)
    with zipfile.ZipFile(f, mode="a") as archive, archive.open(STRATEGY_STATE_FILE, "w", force_zip64=True) as member:
        arrays = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
        values = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in state.items() if k not in arrays}
        np.savez(member, __meta__=np.array(json.dumps({**meta, "strategy": values})), **arrays)


class ArchiveInfo:
    """What a model file holds, read without unpickling anything.

    :param path: path or readable file object (its position is restored)
    """

    def __init__(self, path: Any) -> None:
        start = path.tell() if isinstance(path, io.IOBase) else None
        try:
            with zipfile.ZipFile(path) as archive:
                self.members = archive.namelist()
                has_data = SAVED_DATA_MEMBER in self.members
                self.data: dict[str, Any] = json.loads(archive.read(SAVED_DATA_MEMBER)) if has_data else {}
                self._state = archive.read(STRATEGY_STATE_FILE) if STRATEGY_STATE_FILE in self.members else None
        except zipfile.BadZipFile as e:
            raise ValueError(f"{path!r} is not a model file (not a zip archive: {e})") from e
        finally:
            if start is not None:
                path.seek(start)

    @property
    def is_es(self) -> bool:
        """The file has a strategy state (saved by an sb3-es algorithm)."""
        return self._state is not None

    def policy_class_name(self) -> str:
        """Dotted name of the saved policy class (from the pickle's GLOBAL opcodes, never executed)."""
        return pickled_class_name(self.data.get("policy_class"))

    def read_state(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """The strategy state and the other JSON values, after the format-version check."""
        assert self._state is not None
        with np.load(io.BytesIO(self._state), allow_pickle=False) as data:
            if "__meta__" not in data.files:
                raise ValueError(f"{STRATEGY_STATE_FILE} has no __meta__ entry: not a strategy state written by sb3-es")
            meta = json.loads(str(data["__meta__"]))
            version = meta.pop("format_version", None)
            if version not in SUPPORTED_FORMATS:
                raise ValueError(
                    f"{STRATEGY_STATE_FILE} has format version {version!r}; supported: "
                    f"{', '.join(map(str, SUPPORTED_FORMATS))}. It was written by another version of sb3-es "
                    "(versions 0 and 1: development versions before the strategies' state layouts were fixed)."
                )
            state: dict[str, Any] = meta.pop("strategy")
            for key in data.files:
                if key != "__meta__":
                    state[key] = data[key]  # npy keeps the memory order (C stays Fortran-ordered)
        return state, meta


def check_state_extra(meta: dict[str, Any]) -> None:
    """Refuse a file whose JSON values lack what every state needs besides the strategy's own keys
    (:data:`REQUIRED_EXTRA`; the strategy's keys are checked by its ``set_state``).

    :param meta: the other JSON values read from the file (``extra`` holds the episode RNG state)
    """
    missing = [k for k in REQUIRED_EXTRA if k not in meta.get("extra", {})]
    if missing:
        raise ValueError(
            f"{STRATEGY_STATE_FILE} does not match the strategy: missing keys {missing}. "
            "The file is damaged or was written by an incompatible version of sb3-es."
        )


def check_model_file(
    path: Any, algorithm: str, kwargs: dict[str, Any], custom_objects: dict[str, Any] | None
) -> tuple[Any, dict[str, Any], dict[str, Any], dict[str, Any]]:
    """Checks of ``BaseES.load`` before SB3 reads the file: who saved it, its format, the keyword arguments.

    :param path: path or readable file object
    :param algorithm: name of the loading class
    :param kwargs: the keyword arguments given to ``load`` (checked as in the constructor), new names only
    :param custom_objects: SB3's ``custom_objects``
    :return: the resolved path, the strategy state, the other JSON values, and ``custom_objects`` with the runtime
        settings a file saved with ``save(include=...)`` stores replaced by their defaults (never unpickled)
    """
    path = _resolve_load_path(path)
    info = ArchiveInfo(path)
    if not info.is_es:
        raise ValueError(
            f"{path!r} was saved by another algorithm (policy class {info.policy_class_name()}), "
            f"not by an sb3-es algorithm: load it with that algorithm's load(), not {algorithm}.load()"
        )
    state, meta = info.read_state()
    saved_by = meta.get("algorithm")
    if saved_by is not None and saved_by != algorithm:
        raise ValueError(f"{path!r} was saved by {saved_by}, not {algorithm}: load it with {saved_by}.load()")
    check_hyperparameters(**kwargs)
    # a file saved with save(include=[...]) may store runtime settings: never unpickle them (a factory's module may be
    # missing)
    stored = [k for k in RUNTIME_SETTINGS if k in info.data]
    lost = [k for k in stored if k not in kwargs and info.data[k] != RUNTIME_SETTINGS[k]]  # JSON null/1/"process"
    if lost:
        warnings.warn(
            f"{path!r} stores the runtime settings {lost} (saved with save(include=...)): they are not restored "
            "(defaults used); pass them to load() to use them",
            UserWarning,
            stacklevel=3,
        )
    custom_objects = {**{k: kwargs.get(k, RUNTIME_SETTINGS[k]) for k in stored}, **(custom_objects or {})}
    return path, state, meta, custom_objects


class ESFileMixin:
    """Save and load of :class:`~sb3_es.common.base_es.BaseES` (mixed in before ``BaseAlgorithm``): SB3's zip of the
    model's attributes plus the strategy state, see the module docstring.

    The file holds the attributes SB3 saves (every attribute but :meth:`_excluded_save_params`): their names are part
    of the file format. The methods use the model's ``strategy``, ``_episode_rng``, ``policy``, ``num_timesteps`` and
    ``_generation_start`` (the running generation's start, set while ``learn`` runs one).
    """

    strategy: Any
    policy: Any
    num_timesteps: int
    population_size: int | str
    sigma0: float
    _episode_rng: np.random.Generator
    _generation_start: Any

    def _excluded_save_params(self) -> list[str]:
        """SB3's exclusions, the live objects (strategy: saved as ``es_state.npz``) and the runtime settings."""
        private = ["strategy", "_worker_pool", "_generation_start", "_pending_episodes"]
        return [*super()._excluded_save_params(), *private, *RUNTIME_SETTINGS]  # type: ignore[misc]

    def set_parameters(
        self,
        load_path_or_dict: str | TensorDict,
        exact_match: bool = True,
        device: th.device | str = "auto",
    ) -> None:
        """Load policy parameters as SB3 does (a zip or a dict from ``get_parameters``); the strategy's mean
        moves to them, so training continues from them (a warm start) and ``save`` keeps them.

        :param load_path_or_dict: path or file of a saved model, or a dict of state dicts (see SB3)
        :param exact_match: require parameters for every module of the policy
        :param device: device on which the code should run
        """
        super().set_parameters(load_path_or_dict, exact_match=exact_match, device=device)  # type: ignore[misc]
        if getattr(self, "strategy", None) is not None:
            self.strategy.set_mean(self.policy.get_flat_parameters())

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """Save the model as SB3 does, plus the whole strategy state (RNG included) as an npz member.

        The file is written to a temporary file next to ``path`` and then renamed over it, so a failed
        save leaves the previous file intact. Saved inside a generation (e.g. by ``CheckpointCallback``),
        the file holds the state as of that generation's start, from which training resumes exactly.
        Runtime settings (:data:`RUNTIME_SETTINGS`) are not saved.

        :param path: path (".zip" added when it has no suffix; not a folder) or a writable file object,
            which receives the complete archive in one pass
        :param exclude: attributes to exclude in addition to the default ones
        :param include: attributes to include even if excluded by default
        """
        target = resolve_save_path(path)
        strategy, generation_start = self.strategy, self._generation_start
        extra = {"episode_rng": self._episode_rng.bit_generator.state}
        num_timesteps = self.num_timesteps
        if generation_start is None:
            state = strategy.get_state()
        else:  # the state before this generation's ask(): rewind the RNG for the copy
            current, strategy.rng_state = strategy.rng_state, generation_start.strategy_rng
            try:
                state = strategy.get_state()
            finally:
                strategy.rng_state = current
            extra["episode_rng"] = generation_start.episode_rng
            num_timesteps = generation_start.num_timesteps

        def write_sb3(f: IO[bytes]) -> None:
            current, self.num_timesteps = self.num_timesteps, num_timesteps
            try:
                BaseAlgorithm.save(self, f, exclude=exclude, include=include)  # type: ignore[arg-type]
            finally:
                self.num_timesteps = current

        meta = {"format_version": FORMAT_VERSION, "algorithm": type(self).__name__, "extra": extra}
        write_archive(target, write_sb3, state, meta)

    @classmethod
    def load(
        cls: type[SelfModel],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfModel:
        """Load a model saved by :meth:`save`; ``env`` may be omitted for prediction (rl-zoo3's enjoy does).

        ``sigma0`` and ``population_size`` given here must agree with the saved strategy (its state was built
        for them; rl-zoo3's ``-i`` passes the YAML values): otherwise a ValueError names the parameter.
        Runtime settings (``n_workers``, ``worker_backend``, ``env_factory``, ``ray_address``,
        ``ray_processes_per_actor``) are not in the file: pass them here to use them (a file saved with them, by
        ``save(include=...)``, loads with a warning).
        Keywords given under a former name (``restarts``, ``clip_reward``) are renamed with a ``DeprecationWarning``.

        :param path: path (".zip" tried when missing) or file object
        :param env: new environment (must have the saved spaces)
        :param device: device of the policy
        :param custom_objects: objects that replace saved ones (see SB3)
        :param print_system_info: print saved and current system info
        :param force_reset: reset the environment before training
        :param kwargs: attributes to change on the loaded model (checked as in the constructor)
        :return: the loaded model, strategy state included
        """
        kwargs = rename_deprecated_keywords(kwargs, f"{cls.__name__}.load")
        path, state, meta, custom_objects = check_model_file(path, cls.__name__, kwargs, custom_objects)
        model = super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)  # type: ignore[misc]
        model._restore_strategy(state, meta)
        return model

    def _restore_strategy(self, state: dict[str, Any], meta: dict[str, Any]) -> None:
        """Put a checked strategy state, the episode RNG and the mean policy into the model SB3 has just loaded.

        :param state: the strategy state from :func:`check_model_file`
        :param meta: the other JSON values from :func:`check_model_file`
        """
        check_state_extra(meta)
        try:  # set_state checks the class, layout version, keys and n before it changes anything
            self.strategy.set_state(state)
        except ValueError as e:
            raise ValueError(
                f"{STRATEGY_STATE_FILE} does not match the strategy: {e}. "
                "The file is damaged or was written by an incompatible version of sb3-es."
            ) from None
        self._episode_rng.bit_generator.state = meta["extra"]["episode_rng"]
        self.policy.set_flat_parameters(self.strategy.mean)
        check_strategy_agrees(self.strategy, self.population_size, self.sigma0)
