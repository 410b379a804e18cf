"""Every public function and method of the package documents each of its arguments with a reST ``:param name:`` line.

Checked (found with ``ast``, nothing imported), in every module of ``sb3_es`` but ``sb3_es/benchmark/`` (the
benchmark CLI's internals): module-level functions and the methods of module-level classes whose names do not
start with an underscore (so no dunder method: a class documents its constructor's arguments in its own
docstring), property getters excepted (they take no argument; a setter is checked). Each needs a docstring of
its own, with one ``:param name:`` line per argument (``self``/``cls`` excepted; ``*args``/``**kwargs`` as
``:param args:``/``:param kwargs:``) and no ``:param`` line for an argument it does not have.
"""

import ast
import re
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "sb3_es"
EXCLUDED = (PACKAGE / "benchmark",)
#: decorators that make a method a property getter (no argument to document)
GETTERS = {"property", "functools.cached_property", "cached_property"}

Function = ast.FunctionDef | ast.AsyncFunctionDef


def _modules() -> list[Path]:
    return [p for p in sorted(PACKAGE.rglob("*.py")) if not any(p.is_relative_to(e) for e in EXCLUDED)]


def _public_functions(tree: ast.Module) -> Iterator[tuple[str, Function, bool]]:
    """(qualified name, node, is a method) of the module's public functions and its public classes' public methods."""
    for node in tree.body:
        if isinstance(node, Function) and not node.name.startswith("_"):
            yield node.name, node, False
        elif isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
            for item in node.body:
                if not isinstance(item, Function) or item.name.startswith("_"):
                    continue
                if any(ast.unparse(d) in GETTERS for d in item.decorator_list):
                    continue
                yield f"{node.name}.{item.name}", item, True


def _arguments(node: Function, is_method: bool) -> list[str]:
    args = node.args
    names = [a.arg for a in [*args.posonlyargs, *args.args, *args.kwonlyargs]]
    static = any(ast.unparse(d) == "staticmethod" for d in node.decorator_list)
    if is_method and not static and names and names[0] in ("self", "cls"):
        names = names[1:]
    names += [a.arg for a in (args.vararg, args.kwarg) if a is not None]
    return names


def _offenders() -> list[str]:
    offenders = []
    for path in _modules():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for name, node, is_method in _public_functions(tree):
            where = f"{path.relative_to(ROOT)}:{node.lineno} {name}"
            docstring = ast.get_docstring(node)
            if docstring is None:
                offenders.append(f"{where}: no docstring")
                continue
            arguments = _arguments(node, is_method)
            documented = re.findall(r"^\s*:param (\w+):", docstring, flags=re.MULTILINE)
            missing = [a for a in arguments if a not in documented]
            unknown = [d for d in documented if d not in arguments]
            if missing:
                offenders.append(f"{where}: no :param line for {', '.join(missing)}")
            if unknown:
                offenders.append(f"{where}: :param line for an argument it does not have: {', '.join(unknown)}")
    return offenders


def test_checker_sees_the_package():
    # guards against a walk that silently checks nothing (a moved package, a broken filter)
    modules = _modules()
    assert PACKAGE / "policies.py" in modules and PACKAGE / "strategies" / "base.py" in modules
    assert not any(p.is_relative_to(PACKAGE / "benchmark") for p in modules)
    names = {name for p in modules for name, _, _ in _public_functions(ast.parse(p.read_text(encoding="utf-8")))}
    assert {"check_spaces", "LinearPolicy.forward", "EvolutionStrategy.rng_state", "RamScaleWrapper.reset"} <= names


def test_public_functions_document_every_argument():
    offenders = _offenders()
    assert not offenders, f"{len(offenders)} public functions/methods lack :param lines:\n" + "\n".join(offenders)
