"""The State tab's text when a prototype is selected: which one, and how far to trust it.

A click on a prototype's frame, marker, proxy or gallery picture selects *that prototype*
(not the state under the pointer): the panel opens with "prototype of <class>" and the trust
figures ``ppa trust`` stored in its record (:mod:`core.bench.prototype_trust`: ``seeds``,
``seeds_agreeing``, ``seed_support``, ``same_state_seeds``, ``radius``, ``typicality``,
``coverage``, ``purity``), above the state's own explanation. A set not measured yet says
which command measures it.
"""

from __future__ import annotations

from pathlib import Path

from ppa_viewer.app.data import PrototypeSet, RunData


def trust_command(run_dir: Path) -> str:
    """The command that stores the trust figures of every set of ``run_dir``."""
    return f"ppa trust {run_dir}"


def not_measured(run_dir: Path) -> str:
    """What the panel says for a prototype without trust figures."""
    return f"not measured — run `{trust_command(run_dir)}`"


def _num(v: object, digits: int = 2) -> str:
    """A figure, or "not measurable" (``ppa trust`` stores ``null`` where a figure has no
    states to count: no held-out state of the class, or none nearest this prototype)."""
    if not isinstance(v, int | float) or v != v:
        return "not measurable"
    return f"{float(v):.{digits}f}"


def trust_rows(t: dict | None, class_name: str, run_dir: Path) -> list[str]:
    """Markdown table rows (``| figure | value |``) of one prototype's trust record.

    Parameters
    ----------
    t : the record's ``trust`` dict, or ``None`` when ``ppa trust`` has not measured it.
    class_name : the prototype's class, named in the explanations.
    run_dir : the run (named in the command that measures it).
    """
    if not t:
        return [f"| trust | {not_measured(run_dir)} |"]
    seeds, agree = t.get("seeds"), t.get("seeds_agreeing")
    if seeds:
        support = (f"{_num(t.get('seed_support'))} — {agree} of {seeds} seeds ground a "
                   f"prototype of {class_name} within ρ = {t.get('radius')}·r of it; "
                   f"{t.get('same_state_seeds')} the very same state")
    else:
        support = "not measurable (no seed drawn)"
    return [f"| seed support | {support} |",
            f"| typicality | {_num(t.get('typicality'))} — share of {class_name}'s training "
            f"states at least as far from the class mean |",
            f"| coverage | {_num(t.get('coverage'))} — share of held-out {class_name} states "
            f"whose nearest prototype is this one |",
            f"| purity | {_num(t.get('purity'))} — share of the held-out states it is nearest "
            f"to that are {class_name} |"]


def prototype_title(data: RunData, protos: PrototypeSet, k: int) -> str:
    """``prototype of <class>`` (the words the panel and the frame label open with)."""
    c = int(protos.label[k])
    names = data.ds.class_names
    return f"prototype of {names[c] if 0 <= c < len(names) else c}"


def prototype_markdown(data: RunData, protos: PrototypeSet, k: int) -> str:
    """The panel's head for prototype ``k`` of ``protos``: its name, set, state and trust."""
    c = int(protos.label[k])
    cname = data.ds.class_names[c] if 0 <= c < len(data.ds.class_names) else str(c)
    i = int(protos.index[k])
    filled = " (filled by the missing-class rule)" if protos.is_filled[k] else ""
    out = [f"### {prototype_title(data, protos, k).capitalize()}",
           f"set **{protos.name}**, {cname} #{int(protos.k[k])}{filled} — state {i}", "",
           "| trust | |", "|---|---|",
           *trust_rows(protos.trust_of(k), cname, data.run_dir)]
    return "\n".join(out)


def find_prototype(protos: PrototypeSet | None, k: object) -> int | None:
    """``k`` as a prototype position of ``protos`` if it names a grounded one, else ``None``."""
    try:
        k = int(k)  # type: ignore[call-overload]
    except (TypeError, ValueError):
        return None
    if protos is None or not 0 <= k < len(protos) or not protos.valid[k]:
        return None
    return k
