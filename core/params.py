"""Hyper-parameters scikit-learn style: a config dataclass's fields as an estimator's keywords.

``PPA`` and ``PWNet`` keep their hyper-parameters in one config dataclass and take its
fields as constructor keywords, so ``Est(**est.get_params())`` builds an unfitted copy (what
``sklearn.base.clone`` does) and ``est.set_params(epochs=3)`` changes one.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

C = TypeVar("C")


def with_fields(config: C, overrides: dict[str, Any]) -> C:
    """A copy of the dataclass ``config`` with ``overrides`` applied (``config`` is untouched).

    Raises ``ValueError`` naming the unknown keys and the known ones.
    """
    names = {f.name for f in dataclasses.fields(config)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"unknown hyper-parameter(s) {unknown}; expected some of {sorted(names)}")
    return dataclasses.replace(config, **overrides)
