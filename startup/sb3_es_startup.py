"""sb3-es startup hook for rl-zoo3 (standard library only; installed as a top-level module).

rl-zoo3 has no plugin mechanism: ``--algo`` choices come from ``rl_zoo3.utils.ALGOS`` and the
default config is a YAML file inside rl-zoo3 itself. ``sb3_es.pth`` (Python <= 3.14) or its
PEP 829 twin ``sb3_es.start`` (Python >= 3.15) run :func:`install` at interpreter start. It only
puts a finder on ``sys.meta_path``: nothing is imported until rl-zoo3's own modules are, and then
:func:`sb3_es.zoo.patch_module` registers the algorithms, optuna samplers and default YAML paths.
"""

from __future__ import annotations

import sys

#: modules of rl-zoo3 that get patched right after they are executed
TARGETS = frozenset({"rl_zoo3.utils", "rl_zoo3.hyperparams_opt", "rl_zoo3.exp_manager"})
#: script modules whose source is fixed before it runs (``sb3_es.zoo.fixed_code``): ``rl_zoo3.benchmark``
#: calls ``python enjoy.py``, a file that exists only in a checkout of the rl-zoo3 repository,
#: ``rl_zoo3.record_training`` calls whichever ``python`` is on PATH, and ``rl_zoo3.push_to_hub``
#: writes a model card without ``pip install sb3-es``
SOURCE_FIXED = frozenset({"rl_zoo3.benchmark", "rl_zoo3.record_training", "rl_zoo3.push_to_hub"})


#: set after the first failure: one warning, and rl-zoo3 stays as it was (no further patch)
_failed = False


def _warn(name: str, exc: BaseException) -> None:
    global _failed
    _failed = True
    print(
        f"sb3-es: could not register with rl-zoo3 ({name}: {exc!r}); rl-zoo3 is left as it was, "
        "without the sb3-es algorithms",
        file=sys.stderr,
    )


def _patch(name: str) -> None:
    """Patch ``name`` via ``sb3_es.zoo``; a failure never breaks the interpreter or rl-zoo3 (one warning)."""
    if _failed:
        return
    try:
        from sb3_es import zoo

        zoo.patch_module(name)  # all or nothing: on failure it takes back the patches applied before
    except Exception as exc:
        _warn(name, exc)


class _PatchingLoader:
    """Wraps the real loader of a target module; runs the patch after the module body."""

    def __init__(self, loader: object) -> None:
        self._loader = loader

    def __getattr__(self, attr: str) -> object:  # get_data, get_resource_reader, is_package, ...
        return getattr(self._loader, attr)

    def create_module(self, spec: object) -> object:
        return self._loader.create_module(spec)  # type: ignore[attr-defined]

    def get_code(self, name: str) -> object:  # what ``python -m`` (runpy) runs
        if name in SOURCE_FIXED and not _failed:
            try:
                from sb3_es import zoo

                return zoo.fixed_code(self._loader, name)
            except Exception as exc:  # run upstream's code unchanged
                _warn(name, exc)
        return self._loader.get_code(name)  # type: ignore[attr-defined]

    def exec_module(self, module: object) -> None:
        name = module.__name__  # type: ignore[attr-defined]
        if name in SOURCE_FIXED:
            exec(self.get_code(name), module.__dict__)  # type: ignore[attr-defined]
            return
        self._loader.exec_module(module)  # type: ignore[attr-defined]
        _patch(name)


class ZooFinder:
    """Meta-path finder that only answers for :data:`TARGETS`, by asking the finders after it."""

    def find_spec(self, name: str, path: object = None, target: object = None) -> object:
        if name not in TARGETS and name not in SOURCE_FIXED:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(name, path, target)
            if spec is not None:
                if hasattr(spec.loader, "exec_module"):
                    spec.loader = _PatchingLoader(spec.loader)
                return spec
        return None


def install() -> None:
    """Add the finder once (idempotent); patch target modules that are already imported."""
    if any(type(f).__name__ == "ZooFinder" and type(f).__module__ == __name__ for f in sys.meta_path):
        return
    sys.meta_path.insert(0, ZooFinder())
    for name in TARGETS:
        if name in sys.modules:
            _patch(name)
