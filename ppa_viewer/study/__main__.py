"""``python -m ppa_viewer.study {build,serve,export,analyze} ...``: the study commands.

The same functions the ``ppa study`` subcommands call; useful before they are wired into the
``ppa`` CLI, and for running a server in a subprocess (tests).
"""

from __future__ import annotations

import sys

import tyro

from core.errors import PPAError


def _commands():
    from core.study.config import (
        StudyAnalyzeConfig,
        StudyBuildConfig,
        StudyExportConfig,
        StudyServeConfig,
    )

    def build(cfg):
        from core.study.scenarios import build_cli

        print(build_cli(cfg))

    def serve(cfg):
        from ppa_viewer.study.app import serve as run

        run(cfg)

    def export(cfg):
        from core.study.export import export_cli

        print(export_cli(cfg))

    def analyze(cfg):
        from core.study.export import analyze_cli

        print(analyze_cli(cfg))

    return {"build": (StudyBuildConfig, build), "serve": (StudyServeConfig, serve),
            "export": (StudyExportConfig, export), "analyze": (StudyAnalyzeConfig, analyze)}


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (2 for a user mistake)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = _commands()
    if not argv or argv[0] not in commands:
        print("usage: python -m ppa_viewer.study {build,serve,export,analyze} [--help]",
              file=sys.stderr)
        return 2
    cls, fn = commands[argv[0]]
    cfg = tyro.cli(cls, args=argv[1:], prog=f"ppa study {argv[0]}", description=cls.__doc__)
    try:
        fn(cfg)
    except PPAError as e:
        print(f"ppa study {argv[0]}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
