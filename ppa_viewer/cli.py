"""The ``ppa`` command: thin entry points over ``core``.

Every subcommand parses a dataclass config with tyro and calls one function in ``core``.
A user mistake (:class:`core.errors.PPAError`) is printed as one line and exits with 2.
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Callable

import tyro

from core.errors import PPAError


def _train(cfg) -> None:
    from core.train import train

    card = train(cfg)
    ev = card["evaluation"]
    print(f"{card['env_id']}: {card['timesteps']:,} steps in {card['wall_time_s']:.0f} s, "
          f"return {ev['mean_return']:.2f} ± {ev['std_return']:.2f} over {ev['episodes']} episodes")


def _collect(cfg) -> None:
    from core.dataset import collect_run

    summary = collect_run(cfg)
    print(summary)


def _info(cfg) -> None:
    from core.info import describe

    print(describe(cfg.path))


def _commands() -> dict[str, tuple[type, Callable]]:
    from core.dataset import CollectConfig
    from core.info import InfoConfig
    from core.train import TrainConfig

    return {
        "train": (TrainConfig, _train),
        "collect": (CollectConfig, _collect),
        "info": (InfoConfig, _info),
    }


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ppa`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = _commands()
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in commands:
        names = ", ".join(commands)
        print("usage: ppa {" + names + "} [--help]\n\n"
              "Principal Prototype Analysis: explain RL agents by example.\n\n"
              "  train    train a black-box policy with the registry's recipe\n"
              "  collect  roll a policy out and record latents, actions and frames\n"
              "  info     describe a policy, dataset or run directory\n",
              file=sys.stderr if argv and argv[0] not in ("-h", "--help") else sys.stdout)
        if argv and argv[0] not in ("-h", "--help"):
            print(f"ppa: error: unknown command {argv[0]!r}", file=sys.stderr)
            return 2
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    cls, fn = commands[name]
    cfg = tyro.cli(cls, args=rest, prog=f"ppa {name}", description=cls.__doc__)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            fn(cfg)
    except PPAError as e:
        print(f"ppa {name}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ppa {name}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
