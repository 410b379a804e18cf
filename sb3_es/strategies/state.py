"""The strategies' saved state: one explicit, versioned layout per strategy class.

A strategy class names its state in two class attributes: ``state_fields`` (key in the state -> the attribute
that holds it) and ``state_version``. ``get_state()`` returns exactly those keys, plus

* ``"strategy"``: the class name,
* ``"state_version"``: the layout's version,
* ``"rng_state"``: the state of the strategy's random generator (a dict of ints and strings).

The keys, not the attribute names, are the file format: renaming an attribute changes its entry in
``state_fields`` only, and adding or removing a key bumps ``state_version``. A state of another class, of another
version or with other keys is refused with a ``ValueError`` naming the difference, before anything is changed.
Keys that hold no attribute (computed by ``get_state``, e.g. a running computation's result) are listed in the
class's ``computed_state_keys``. Attributes that are not state (a running thread, the random generator object
itself) are listed in its ``transient_attributes``; the tests check that every other attribute is in
``state_fields``.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import numpy as np

#: keys of every state besides the class's ``state_fields``
HEADER_KEYS = ("strategy", "state_version", "rng_state")


def collect_state(obj: object, fields: Mapping[str, str], version: int, rng: np.random.Generator) -> dict[str, Any]:
    """The state dict of ``obj``: deep copies of its ``fields``, the header and the generator's state.

    :param obj: the strategy
    :param fields: key -> attribute name
    :param version: the layout's version
    :param rng: the strategy's random generator
    """
    state: dict[str, Any] = {"strategy": type(obj).__name__, "state_version": version}
    for key, attribute in fields.items():
        state[key] = copy.deepcopy(getattr(obj, attribute))
    state["rng_state"] = copy.deepcopy(rng.bit_generator.state)
    return state


def check_state(
    state: Mapping[str, Any], expected: str, version: int, fields: Mapping[str, str], computed: tuple[str, ...] = ()
) -> dict[str, Any]:
    """Refuse a state of another class, version or layout; return a copy without ``"strategy"`` and ``"state_version"``.

    :param state: a ``get_state()`` (left unchanged)
    :param expected: class name of the strategy that loads it
    :param version: the loading class's ``state_version``
    :param fields: the loading class's ``state_fields``
    :param computed: further keys of the layout that are no attribute (the class's ``computed_state_keys``)
    """
    state = dict(state)
    name = state.pop("strategy", None)
    if name != expected:
        raise ValueError(f"state is of strategy {name!r}, cannot load it into {expected}")
    found = state.pop("state_version", None)
    if found != version:
        raise ValueError(f"{expected} state has state_version {found!r}, this version of sb3-es reads {version}")
    expected_keys = {*fields, *computed, "rng_state"}
    missing, unknown = sorted(expected_keys - set(state)), sorted(set(state) - expected_keys)
    if missing or unknown:
        raise ValueError(f"{expected} state does not match its layout: missing keys {missing}, unknown keys {unknown}")
    return state


def apply_state(obj: object, fields: Mapping[str, str], state: Mapping[str, Any]) -> None:
    """Set the attributes of ``fields`` from a state checked by :func:`check_state` (deep copies).

    :param obj: the strategy
    :param fields: key -> attribute name
    :param state: the checked state
    """
    for key, attribute in fields.items():
        setattr(obj, attribute, copy.deepcopy(state[key]))


def generator_from_state(rng_state: Mapping[str, Any]) -> np.random.Generator:
    """A new ``np.random.Generator`` in the saved state.

    :param rng_state: a ``bit_generator.state`` dict (its ``"bit_generator"`` names the numpy class)
    """
    bit_generator = getattr(np.random, rng_state["bit_generator"])()
    bit_generator.state = copy.deepcopy(dict(rng_state))
    return np.random.Generator(bit_generator)
