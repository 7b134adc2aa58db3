"""Where a Stable-Baselines3 or rl-baselines3-zoo agent's files are, and which algorithm saved it.

:func:`sb3_files` lists every file loading an agent may read (the zip, its model card,
VecNormalize statistics, the zoo's ``config.yml``), :func:`find_files` reads them,
:func:`sb3_algo_of_zip` tells the algorithm from the zip's ``data`` JSON and :func:`load_sb3`
loads the model on CPU. :mod:`core.agents.policy` splits what these load into
``pi(s) = W f_enc(s) + b``.
"""

from __future__ import annotations

import json
import warnings
import zipfile
from pathlib import Path

from core.agents.gym_compat import GymAlias
from core.errors import PolicyError
from core.types import WrapperSpec

#: SB3's own algorithms ppa splits (lower-case, as in a policy module's path).
ALGOS = ("ppo", "a2c", "dqn", "sac", "td3")
#: sb3-contrib's (``pip install sb3-contrib``): algo name -> class name
CONTRIB = {"qrdqn": "QRDQN", "tqc": "TQC", "trpo": "TRPO", "maskableppo": "MaskablePPO",
           "ars": "ARS", "crossq": "CrossQ"}
SUPPORTED = ("PPO, A2C, DQN, SAC, TD3 and sb3-contrib's QR-DQN, TQC, TRPO, MaskablePPO, ARS, "
             "CrossQ")
RECURRENT = ("RecurrentPPO is not supported: its LSTM state makes the action depend on the past "
             "observations, not on the observation alone, so no f_enc(s) exists; supported: "
             f"{SUPPORTED}")
# an sb3-contrib zip's policy module -> its algo (TRPO's policy is SB3's own ActorCriticPolicy)
_CONTRIB_MODULES = {"sb3_contrib.qrdqn.": "qrdqn", "sb3_contrib.tqc.": "tqc",
                    "sb3_contrib.ars.": "ars", "sb3_contrib.crossq.": "crossq",
                    "sb3_contrib.common.maskable.": "maskableppo"}




def sb3_algo_of_zip(path: Path) -> str:
    """Which SB3 algorithm saved ``path`` (read from the zip's ``data`` JSON)."""
    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, OSError) as e:
        raise PolicyError(f"{path} is not a Stable-Baselines3 zip ({e})") from e
    module = str(data.get("policy_class", {}).get("__module__", ""))
    for algo in ALGOS:
        if f".{algo}." in module:
            return algo
    for prefix, algo in _CONTRIB_MODULES.items():
        if module.startswith(prefix):
            return algo
    if module.startswith("sb3_contrib.common.recurrent."):
        raise PolicyError(f"{path}: {RECURRENT}")
    if module.endswith("common.policies"):  # ActorCriticPolicy: PPO, A2C or TRPO
        if "cg_max_steps" in data:
            return "trpo"
        return "ppo" if "n_epochs" in data or "clip_range" in data else "a2c"
    raise PolicyError(f"{path}: cannot tell the SB3 algorithm from policy module {module!r}; "
                      f"supported: {SUPPORTED}")


def algo_class(algo: str, path: Path):
    """The SB3 or sb3-contrib class of ``algo``."""
    if algo not in CONTRIB:
        import stable_baselines3 as sb3

        return getattr(sb3, algo.upper())
    try:
        import sb3_contrib
    except ImportError as e:
        raise PolicyError(f"{path} was saved by sb3-contrib's {CONTRIB[algo]}: pip install "
                          "sb3-contrib (or ppa-viewer[contrib])") from e
    return getattr(sb3_contrib, CONTRIB[algo])


def load_sb3(path: Path):
    """Load an SB3 zip on CPU, tolerating agents saved by older zoo releases."""
    algo = sb3_algo_of_zip(path)
    cls = algo_class(algo, path)
    custom = {"learning_rate": 0.0, "lr_schedule": lambda _: 0.0, "clip_range": lambda _: 0.0,
              "exploration_schedule": lambda _: 0.0}
    with GymAlias(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            model = cls.load(path, device="cpu", custom_objects=custom)
        except Exception as e:
            raise PolicyError(f"cannot load SB3 {cls.__name__} from {path}: {e}") from e
    return algo, model


def _zoo_yaml_loader():
    """yaml's safe loader plus the one Python tag rl-zoo writes: ``!!python/object/apply:
    collections.OrderedDict`` over a list of pairs, built as an OrderedDict (no other tag)."""
    from collections import OrderedDict

    import yaml

    class ZooLoader(yaml.SafeLoader):
        pass

    def ordered_dict(loader, node):
        return OrderedDict(*loader.construct_sequence(node, deep=True))

    ZooLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict",
                              ordered_dict)
    return ZooLoader


def zoo_config(cfg_path: Path) -> dict:
    import yaml

    try:
        raw = yaml.load(cfg_path.read_text(), Loader=_zoo_yaml_loader())
    except (yaml.YAMLError, OSError, UnicodeDecodeError, TypeError, ValueError) as e:
        raise PolicyError(f"cannot read zoo config {cfg_path}: {' '.join(str(e).split())}") from e
    if isinstance(raw, list):  # OrderedDict dumped as a list of pairs
        try:
            raw = dict(raw)
        except (TypeError, ValueError) as e:
            raise PolicyError(f"zoo config {cfg_path} is not a mapping ({e})") from e
    if not isinstance(raw, dict | None):
        raise PolicyError(f"zoo config {cfg_path} is not a mapping")
    return dict(raw or {})


def wrappers_from_zoo(cfg: dict, env_id: str) -> WrapperSpec:
    wrapper = str(cfg.get("env_wrapper", ""))
    atari = "AtariWrapper" in wrapper or "NoFrameskip" in env_id or env_id.startswith("ALE/")
    frame_stack = int(cfg.get("frame_stack", 4 if atari else 1) or 1)
    return WrapperSpec(atari=atari, frame_stack=frame_stack)


def sb3_zip(path: Path) -> Path:
    """The SB3 zip a file or directory names (a directory: ``model.zip``, else its only zip)."""
    if not path.is_dir():
        return path
    if (path / "model.zip").exists():
        return path / "model.zip"
    zips = sorted(path.glob("*.zip"))
    if not zips:
        raise PolicyError(f"no SB3 .zip policy in directory {path}")
    if len(zips) > 1:
        raise PolicyError(f"several .zip files in {path}: {[z.name for z in zips]}; name one")
    return zips[0]


def sb3_files(path: str | Path) -> list[Path]:
    """Every file loading the SB3 agent at ``path`` may read, present or not: the zip, its
    model card, VecNormalize statistics (beside it or in the zoo's ``<stem>/``) and zoo config.
    :mod:`core.agents.trust` fingerprints exactly these."""
    zpath = sb3_zip(Path(path))
    stem_dir = zpath.with_suffix("")  # zoo: <Env>.zip beside <Env>/
    return [zpath, zpath.with_name("model_card.json"), zpath.with_name("vecnormalize.pkl"),
            stem_dir / "vecnormalize.pkl", stem_dir / "config.yml"]


def find_files(path: Path) -> tuple[Path, Path | None, dict, dict]:
    """Locate ``(zip, vecnormalize, model_card, zoo_config)`` for a file or directory."""
    zpath, card_path, *vns, cfg_path = sb3_files(path)
    try:
        card = json.loads(card_path.read_text()) if card_path.exists() else {}
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise PolicyError(f"cannot read model card {card_path}: {e}") from e
    if not isinstance(card, dict):
        raise PolicyError(f"model card {card_path} is not a JSON object")
    vn = next((cand for cand in vns if cand.exists()), None)
    cfg = zoo_config(cfg_path) if cfg_path.exists() else {}
    return zpath, vn, card, cfg
