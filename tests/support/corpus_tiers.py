"""Parametrized tests in two tiers: ``make test`` runs a few representatives of each kind
(of submission, of configuration), ``make test-heavy`` the rest (CI runs both, so each runs
once), and a corpus module's fixture grades only the entries its selected tests read.

A test names what it reads by its parameter (``tiered(...)``) or by ``@uses("name", ...)``;
a test that reads every graded entry (``for name, grade in graded.items()``) reads those of its
own run's tier.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable
from typing import Any, TypeVar

import pytest

T = TypeVar("T")


def entry_name(value: Any) -> str:
    """A corpus entry's name: a string itself, else its ``name``."""
    return value if isinstance(value, str) else str(getattr(value, "name", value))


def tiered(
    values: Iterable[T], fast: Collection[str], name: Callable[[T], str] = entry_name
) -> list[Any]:
    """``values`` as test parameters named ``name(value)``; those not in ``fast`` run in
    ``make test-heavy`` only."""
    return [
        pytest.param(v, id=name(v), marks=() if name(v) in fast else (pytest.mark.heavy,))
        for v in values
    ]


def uses(*names: str) -> pytest.MarkDecorator:
    """The corpus entries a test reads by name."""
    return pytest.mark.uses(*names)


def needed(request: pytest.FixtureRequest, name: Callable[[Any], str] = entry_name) -> set[str]:
    """The entries the requesting module's selected tests read: each one's parameter values,
    named by ``name``, and the names of its ``uses`` mark."""
    found: set[str] = set()
    for item in request.session.items:
        if getattr(item, "module", None) is not request.module:
            continue
        for mark in item.iter_markers("uses"):
            found.update(mark.args)
        callspec = getattr(item, "callspec", None)
        if callspec is not None:
            found.update(name(value) for value in callspec.params.values())
    return found
