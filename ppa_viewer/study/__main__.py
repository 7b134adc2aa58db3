"""``python -m ppa_viewer.study {build,serve,export,analyze} ...``: the same as ``ppa study ...``.

Kept for running a study server in a subprocess (tests); all parsing lives in ``ppa_viewer.cli``.
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    """Forward to ``ppa study``."""
    from ppa_viewer.cli import main as ppa_main

    return ppa_main(["study", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
