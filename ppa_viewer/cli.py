"""The ``ppa`` command: thin entry points over ``core`` (and the viser apps).

Every subcommand parses one dataclass config with tyro and calls one function; a function
that returns a string has it printed. A user mistake (:class:`core.errors.PPAError`) is
printed as one line on stderr and exits with 2, never as a traceback.
"""

from __future__ import annotations

import difflib
import importlib
import sys
import warnings
from dataclasses import dataclass

import tyro

from core.errors import PPAError


@dataclass(frozen=True)
class Command:
    """One subcommand: where its config class and its function live."""

    config: str  # "module:Class"
    function: str  # "module:function"
    help: str


COMMANDS: dict[str, Command] = {
    "explore": Command("ppa_viewer.explore:ExploreConfig", "ppa_viewer.explore:explore",
                       "the main job: collect, discover, PW-Net (cached), then open the viewer"),
    "train": Command("core.agents.config:TrainConfig", "ppa_viewer.cli:train_main",
                     "train a black-box policy with the registry's recipe (resumable)"),
    "collect": Command("core.data.config:CollectConfig", "core.data.dataset:collect_run",
                       "roll a policy out and record latents, actions and frames"),
    "discover": Command("core.discovery.config:DiscoverConfig", "core.discovery.run:discover_run",
                        "discover prototypes (PPA on manifold) for a run's dataset"),
    "pwnet": Command("core.pwnet.config:PWNetRunConfig", "core.pwnet.run:run_pwnet",
                     "train a PW-Net on a prototype source (ppa, heuristic, kmeans, ...)"),
    "evaluate": Command("core.bench.config:EvaluateConfig", "core.bench.evaluation:run_evaluate",
                        "evaluate a method: trainings x episodes, mean ± SE, fidelity"),
    "quality": Command("core.bench.config:QualityConfig", "core.bench.quality:run_quality",
                       "explanation quality of prototype sets: agreement, deletion, stability, coverage"),
    "trust": Command("core.bench.config:TrustConfig", "core.bench.prototype_trust:run_trust",
                     "per-prototype trust: seed support, typicality, coverage (into prototypes.json)"),
    "table": Command("core.bench.config:TableConfig", "core.bench.table:run_table",
                     "the paper's results tables from stored evaluations (Markdown, CSV)"),
    "ablate": Command("core.bench.config:AblateConfig", "core.bench.ablate:run_ablate",
                      "sweep a discovery hyper-parameter (parallel, resumable; CSV + PNG)"),
    "ablate-figure": Command("core.bench.config:AblateFigureConfig",
                             "core.bench.figures:ablation_figure",
                             "every finished ablation sweep of a run in one PNG grid"),
    "view": Command("ppa_viewer.app.server:ViewConfig", "ppa_viewer.app.server:view",
                    "open the explorer in the browser (viser)"),
    "info": Command("core.info:InfoConfig", "core.info:info_main",
                    "describe a policy, dataset or run directory"),
    "study build": Command("core.study.config:StudyBuildConfig", "core.study.scenarios:build_cli",
                           "make the user-study scenarios from a TOML config"),
    "study serve": Command("core.study.config:StudyServeConfig", "ppa_viewer.study.app:serve",
                           "serve the user study in the browser"),
    "study export": Command("core.study.config:StudyExportConfig", "core.study.export:export_cli",
                            "export all responses as tidy CSV and JSON"),
    "study links": Command("core.study.config:StudyLinksConfig", "core.study.links:links_cli",
                           "a CSV of signed participant links (?pid=ID&sig=...)"),
    "study analyze": Command("core.study.analysis_config:StudyAnalyzeConfig",
                             "core.study.analysis:analyze_cli",
                             "group x ID/OOD interaction and PPA vs heuristic, per participant"),
    "study power": Command("core.study.analysis_config:StudyPowerConfig", "core.study.power:power_cli",
                           "participants needed: power of the main test by simulation (CSV + PNG)"),
    "study simulate": Command("core.study.analysis_config:StudySimulateConfig",
                              "core.study.simulate:simulate_cli",
                              "answers of scripted participants with known effects"),
}


def _resolve(ref: str):
    module, name = ref.split(":")
    return getattr(importlib.import_module(module), name)


def train_main(cfg) -> str:
    """``ppa train``: train and print the model card's headline."""
    from core.agents.train import train

    card = train(cfg)
    ev = card["evaluation"]
    return (f"{card['env_id']}: {card['timesteps']:,} steps in {card['wall_time_s']:.0f} s, "
            f"return {ev['mean_return']:.2f} ± {ev['std_return']:.2f} over {ev['episodes']} episodes")


def usage() -> str:
    lines = ["usage: ppa COMMAND [--help]", "",
             "PPA Viewer: explain trained RL agents by example (Principal Prototype Analysis).", ""]
    width = max(len(n) for n in COMMANDS)
    lines += [f"  {name:<{width}}  {cmd.help}" for name, cmd in COMMANDS.items()]
    lines += ["", "Run `ppa COMMAND --help` for a command's options."]
    return "\n".join(lines)


GROUPS = sorted({name.split()[0] for name in COMMANDS if " " in name})


def group_usage(group: str) -> str:
    """``ppa study --help``: the group's subcommands."""
    subs = {n: c for n, c in COMMANDS.items() if n.startswith(group + " ")}
    width = max(len(n) for n in subs)
    lines = [f"usage: ppa {group} SUBCOMMAND [--help]", ""]
    lines += [f"  {n:<{width}}  {c.help}" for n, c in subs.items()]
    lines += ["", f"Run `ppa {group} SUBCOMMAND --help` for its options."]
    return "\n".join(lines)


#: Warnings of other packages that say nothing to a user of ``ppa`` (module, category, message).
THIRD_PARTY_NOISE = [
    ("", DeprecationWarning, r"builtin type (SwigPyPacked|SwigPyObject|swigvarlink) has no"),
    ("", ImportWarning, r".*"),  # umap probes for TensorFlow / numba-CUDA on import
    ("", UserWarning, r"n_jobs value .* overridden to 1 by setting random_state"),  # umap + seed
    # viser, when a tab closes while the viewer still updates it: nothing is lost or wrong
    ("", UserWarning, r"Queued a \w+ on a closed connection"),
]


def quiet_third_party_warnings() -> None:
    """Filter :data:`THIRD_PARTY_NOISE` (our own warnings still show)."""
    for module, category, message in THIRD_PARTY_NOISE:
        warnings.filterwarnings("ignore", message=message, category=category, module=module)


def did_you_mean(what: str) -> str:
    """`` (did you mean 'explore'?)`` for a mistyped command, or nothing."""
    close = difflib.get_close_matches(what, list(COMMANDS), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def positional_misuse(cls: type, args: list[str], prog: str = "ppa") -> str | None:
    """The one-line error for ``--name VALUE`` given for a positional field of ``cls``, else None.

    tyro answers ``ppa explore --policy X`` with "Unrecognized options: --policy, X", which
    does not say that POLICY goes without its flag.
    """
    import typing

    hints = typing.get_type_hints(cls, include_extras=True)
    for name, hint in hints.items():
        if tyro.conf.Positional not in getattr(hint, "__metadata__", ()):
            continue
        flag = "--" + name.replace("_", "-")
        for i, a in enumerate(args):
            if a == flag or a.startswith(flag + "="):
                value = a[len(flag) + 1:] if "=" in a else (args[i + 1] if i + 1 < len(args) else "...")
                return (f"{name.upper()} is positional: write `{prog} {value}`, "
                        f"not `{prog} {flag} {value}`")
    return None


def _split(argv: list[str]) -> tuple[str | None, list[str]]:
    if len(argv) >= 2 and f"{argv[0]} {argv[1]}" in COMMANDS:
        return f"{argv[0]} {argv[1]}", argv[2:]
    if argv and argv[0] in COMMANDS:
        return argv[0], argv[1:]
    return None, argv


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ppa`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0 if argv else 2
    name, rest = _split(argv)
    if name is None and argv[0] in GROUPS and (len(argv) == 1 or argv[1] in ("-h", "--help")):
        print(group_usage(argv[0]))
        return 0 if len(argv) > 1 else 2
    if name is None:
        what = " ".join(argv[:2]) if argv[0] in GROUPS else argv[0]
        print(f"ppa: error: unknown command {what!r}{did_you_mean(what)}", file=sys.stderr)
        print("Run `ppa --help` for the list of commands.", file=sys.stderr)
        return 2
    cmd = COMMANDS[name]
    cls = _resolve(cmd.config)
    misuse = positional_misuse(cls, rest, f"ppa {name}")
    if misuse:
        print(f"ppa {name}: error: {misuse}", file=sys.stderr)
        return 2
    try:
        cfg = tyro.cli(cls, args=rest, prog=f"ppa {name}", description=cls.__doc__)
    except BrokenPipeError:  # `ppa x --help | head`: the reader left, nothing to report
        sys.stderr.close()
        return 0
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            quiet_third_party_warnings()
            result = _resolve(cmd.function)(cfg)
    except PPAError as e:
        print(f"ppa {name}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ppa {name}: interrupted", file=sys.stderr)
        return 130
    if isinstance(result, str) and result:
        try:
            print(result)
        except BrokenPipeError:  # `ppa x | head`: the reader left early
            sys.stderr.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
