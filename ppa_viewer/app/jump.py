"""Go to: a state id or a prototype name typed in the State tab, resolved to a dataset row."""

from __future__ import annotations

import numpy as np


def resolve_jump(text: str, n: int, proto_names: list[str], proto_rows: np.ndarray,
                 proto_valid: np.ndarray) -> int:
    """The dataset row ``text`` names: a state id (``"123"``) or a prototype's name.

    A prototype is named as in the panel (``"left#0"``) or by its position in the set
    (``"p3"``). Case and surrounding spaces do not matter.

    Raises
    ------
    ValueError
        One line saying what was typed, and what is accepted.
    """
    t = text.strip()
    if not t:
        raise ValueError("go to: type a state id or a prototype name")
    if t.lstrip("-").isdigit():
        i = int(t)
        if not 0 <= i < n:
            raise ValueError(f"go to: no state {i}: this run has states 0..{n - 1}")
        return i
    low = t.lower()
    k = next((j for j, name in enumerate(proto_names) if name.lower() == low
              or name.lower().removesuffix(" (filled)") == low), None)
    if k is None and low.startswith("p") and low[1:].isdigit() and int(low[1:]) < len(proto_names):
        k = int(low[1:])
    if k is None:
        shown = ", ".join(proto_names[:4]) + (", ..." if len(proto_names) > 4 else "")
        raise ValueError(f"go to: {t!r} is neither a state id (0..{n - 1}) nor a prototype "
                         f"({shown or 'this set has none'})")
    if not proto_valid[k]:
        raise ValueError(f"go to: prototype {proto_names[k]} has no state (its class was never seen)")
    return int(proto_rows[k])
