"""A run folder never makes us load code it brings along (core.agents.trust)."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from core.agents.trust import check_trusted, fingerprint, trust
from core.data.config import CollectConfig
from core.data.dataset import collect_run
from core.errors import PPAError

REPO = Path(__file__).resolve().parents[2]
CARTPOLE = REPO / "assets" / "policies" / "CartPole-v1"


class Payload:
    """Unpickling this runs a shell command: what a malicious run folder would ship."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    r = tmp_path_factory.mktemp("trust") / "run"
    collect_run(CollectConfig(policy=CARTPOLE, out=r, steps=300, n_envs=2, frames=False,
                              progress=False))
    return r


def ppa(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ppa_viewer.cli", *args], capture_output=True,
                          text=True, cwd=REPO)


@pytest.mark.parametrize("command", [["pwnet", "--prototypes", "heuristic"],
                                     ["evaluate", "--method", "blackbox"]])
def test_a_manifest_pointing_at_a_payload_is_refused_before_it_runs(run, tmp_path, command):
    marker = tmp_path / "pwned"
    payload = tmp_path / "agent.pt"
    torch.save(Payload(marker), payload)
    evil = tmp_path / "evil_run"
    shutil.copytree(run, evil)
    manifest = evil / "dataset" / "manifest.json"
    m = json.loads(manifest.read_text())
    m["policy"]["source"] = str(payload)
    manifest.write_text(json.dumps(m))
    proc = ppa(command[0], str(evil), *command[1:])
    assert proc.returncode == 2, proc.stderr
    assert "loading it would run its code" in proc.stderr and "--policy" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not marker.exists(), "the payload ran"


def test_naming_a_policy_yourself_is_trusting_it(tmp_path):
    """The refusal is about who named the file: named by the user, it is loaded (and runs)."""
    marker = tmp_path / "ran"
    payload = tmp_path / "agent.pt"
    torch.save(Payload(marker), payload)
    proc = ppa("collect", "--policy", str(payload), "--env", "CartPole-v1", "--out",
               str(tmp_path / "r"), "--steps", "10", "--no-progress")
    assert marker.exists()  # unpickled because the user asked for it
    assert proc.returncode == 2  # and then refused: it is not a torch module


@pytest.mark.slow  # ppa collect, twice, in subprocesses
def test_a_policy_collected_here_may_be_reloaded_until_its_bytes_change(tmp_path):
    mine = tmp_path / "my_policy"
    shutil.copytree(CARTPOLE, mine)
    r = tmp_path / "run"
    collect_run(CollectConfig(policy=mine, out=r, steps=300, n_envs=2, frames=False,
                              progress=False))
    check_trusted(str(mine), r)  # collected here: trusted
    proc = ppa("pwnet", str(r), "--prototypes", "heuristic", "--epochs", "1")
    assert proc.returncode == 0, proc.stderr
    with open(mine / "model_card.json", "a") as f:
        f.write(" ")
    with pytest.raises(PPAError, match="has changed since"):
        check_trusted(str(mine), r)


def test_shipped_policies_are_trusted_without_a_record(run):
    check_trusted(str(CARTPOLE), run)
    assert fingerprint(CARTPOLE) is not None


def test_trust_store_is_private(tmp_path):
    mine = tmp_path / "p"
    shutil.copytree(CARTPOLE, mine)
    trust(mine)
    store = Path(os.environ["PPA_TRUST_FILE"])
    assert store.stat().st_mode & 0o077 == 0
    assert str(mine.resolve()) in json.loads(store.read_text())


YAML_PAYLOAD = '!!python/object/apply:os.system ["touch {marker}"]\n'


def _plant(kind: str, policy: Path, marker: Path) -> None:
    """Put a payload where the loader of ``policy`` reads a side file."""
    if kind == "vecnormalize":
        with open(policy / "vecnormalize.pkl", "wb") as f:
            pickle.dump(Payload(marker), f)
    else:  # the zoo config of <stem>.zip: <stem>/config.yml
        (zip_stem,) = [z.with_suffix("") for z in policy.glob("*.zip")]
        zip_stem.mkdir(exist_ok=True)
        (zip_stem / "config.yml").write_text(YAML_PAYLOAD.format(marker=marker))


@pytest.mark.slow  # ppa collect in-process, ppa pwnet in a subprocess
@pytest.mark.parametrize("kind,zip_name", [("vecnormalize", "model.zip"), ("config", "model.zip"),
                                           ("config", "checkpoints.zip")])
def test_a_trusted_policy_refuses_side_files_that_appear_after_collect(tmp_path, kind, zip_name):
    """Trust covers every file the loader reads, not the zip alone: a ``vecnormalize.pkl`` or a
    zoo ``config.yml`` planted beside a trusted policy makes its runs refuse to reload it."""
    mine = tmp_path / "my_policy"
    mine.mkdir()
    shutil.copy(CARTPOLE / "model.zip", mine / zip_name)
    shutil.copy(CARTPOLE / "model_card.json", mine / "model_card.json")
    r = tmp_path / "run"
    collect_run(CollectConfig(policy=mine, out=r, steps=200, n_envs=1, frames=False,
                              progress=False))
    check_trusted(str(mine), r)  # collected here: trusted
    marker = tmp_path / "pwned"
    _plant(kind, mine, marker)
    proc = ppa("pwnet", str(r), "--prototypes", "heuristic", "--epochs", "1")
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "has changed since" in proc.stderr and "Traceback" not in proc.stderr
    assert not marker.exists(), "the payload ran"
    assert not (r / "pwnet").exists()


def test_zoo_yaml_is_read_safely_even_when_the_user_names_the_policy(tmp_path):
    """Only the zoo's OrderedDict tag is built; ``os.system`` and the like are refused unrun."""
    from core.agents.policy import load_policy
    from core.agents.sb3_files import zoo_config as _zoo_config
    from core.errors import PolicyError

    mine = tmp_path / "zoo"
    mine.mkdir()
    shutil.copy(CARTPOLE / "model.zip", mine / "CartPole-v1.zip")
    marker = tmp_path / "pwned"
    _plant("config", mine, marker)
    with pytest.raises(PolicyError, match="cannot read zoo config"):
        load_policy(mine)
    assert not marker.exists(), "the YAML payload ran"
    good = tmp_path / "config.yml"
    good.write_text("!!python/object/apply:collections.OrderedDict\n"
                    "- - - n_envs\n    - 16\n  - - env_wrapper\n    - - a.B:\n          k: 1\n")
    cfg = _zoo_config(good)
    assert cfg == {"n_envs": 16, "env_wrapper": [{"a.B": {"k": 1}}]}


def test_the_committed_sha256sums_list_the_shipped_files():
    """``assets/SHA256SUMS`` is what ``python -m core.agents.trust`` writes from the files now."""
    from core.agents.trust import SUMS, shipped_sums_text

    assert SUMS.read_text() == shipped_sums_text(), "run python -m core.agents.trust and commit"


def test_a_run_copied_into_assets_is_not_trusted_by_its_place(run, tmp_path):
    """Only files listed in SHA256SUMS are shipped: ``assets/runs/evil/policy.pt`` is refused."""
    from core.agents.trust import ASSETS, is_shipped

    evil = ASSETS / "runs" / f"evil_{os.getpid()}"
    marker = tmp_path / "pwned"
    try:
        shutil.copytree(run, evil)
        torch.save(Payload(marker), evil / "policy.pt")
        manifest = evil / "dataset" / "manifest.json"
        m = json.loads(manifest.read_text())
        m["policy"]["source"] = str(evil / "policy.pt")
        manifest.write_text(json.dumps(m))
        assert not is_shipped(evil / "policy.pt")
        proc = ppa("pwnet", str(evil), "--prototypes", "heuristic", "--epochs", "1")
        assert proc.returncode == 2, proc.stderr
        assert "loading it would run its code" in proc.stderr and "Traceback" not in proc.stderr
        assert not marker.exists(), "the payload ran"
    finally:
        shutil.rmtree(evil, ignore_errors=True)
    assert is_shipped(CARTPOLE) and is_shipped(CARTPOLE / "model.zip")


def _name_policy(run: Path, tmp_path: Path, spec: str) -> Path:
    """A private copy of ``run`` whose manifest names the policy ``spec``."""
    evil = Path(shutil.copytree(run, tmp_path / "evil_run"))
    manifest = evil / "dataset" / "manifest.json"
    m = json.loads(manifest.read_text())
    m["policy"]["source"] = spec
    manifest.write_text(json.dumps(m))
    return evil


def _one_line_refusal(proc: subprocess.CompletedProcess) -> None:
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout


@pytest.mark.parametrize("spec", ["this.nothing:make", "evilpkg.sub:make", "evilpkg:make"])
def test_the_trust_check_never_imports_a_module_a_manifest_names(run, tmp_path, spec):
    """Deciding trust reads bytes: ``this`` (which prints the Zen of Python when imported) and
    a package whose ``__init__`` runs a payload are not imported by the check."""
    marker = tmp_path / "pwned"
    pkg = tmp_path / "lib" / "evilpkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(f"import pathlib\npathlib.Path({str(marker)!r}).touch()\n")
    (pkg / "sub.py").write_text("def make():\n    raise SystemExit('ran')\n")
    evil = _name_policy(run, tmp_path, spec)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path / "lib"), str(REPO)])}
    proc = subprocess.run([sys.executable, "-m", "ppa_viewer.cli", "pwnet", str(evil),
                           "--prototypes", "heuristic", "--epochs", "1"], capture_output=True,
                          text=True, cwd=REPO, env=env)
    _one_line_refusal(proc)
    assert "loading it would run its code" in proc.stderr
    assert "Beautiful is better" not in proc.stdout + proc.stderr, "the check imported `this`"
    assert not marker.exists(), "the check imported the package"


def test_a_module_factory_is_fingerprinted_with_every_init_on_its_way(tmp_path, monkeypatch):
    from core.agents.trust import module_files

    pkg = tmp_path / "p" / "q"
    pkg.mkdir(parents=True)
    for f in (tmp_path / "p" / "__init__.py", pkg / "__init__.py", pkg / "m.py"):
        f.write_text("")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert module_files("p.q.m") == [tmp_path / "p" / "__init__.py", pkg / "__init__.py",
                                     pkg / "m.py"]
    assert module_files("p.q.nothing") is None and module_files("p.q.m.x") is None
    assert module_files("sys") is None  # builtin: no file to fingerprint


def test_a_trust_file_that_is_a_directory_is_one_line(run, tmp_path):
    env = {**os.environ, "PPA_TRUST_FILE": str(tmp_path)}
    mine = Path(shutil.copytree(CARTPOLE, tmp_path / "mine"))  # not shipped: the store decides
    evil = _name_policy(run, tmp_path, str(mine))
    for args in (["pwnet", str(evil), "--prototypes", "heuristic", "--epochs", "1"],
                 ["collect", "--policy", str(mine),
                  "--out", str(tmp_path / "r"), "--steps", "10", "--no-progress"]):
        proc = subprocess.run([sys.executable, "-m", "ppa_viewer.cli", *args],
                              capture_output=True, text=True, cwd=REPO, env=env)
        _one_line_refusal(proc)
        assert "PPA_TRUST_FILE" in proc.stderr and "is not a file" in proc.stderr
