"""The ``ppa`` command's edges: help that reads right, mistakes that say what was meant."""

from __future__ import annotations

import re

import pytest

from ppa_viewer.cli import COMMANDS, did_you_mean, main


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_help_is_clean(name, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*name.split(), "--help"])
    assert exc.value.code == 0
    flat = re.sub(r"[\s│╭╮╰╯─]+", " ", capsys.readouterr().out)
    twice = re.findall(r"\(default: [^)]*\)\.? \(default: [^)]*\)", flat)
    assert not twice, f"ppa {name} --help states a default twice: {twice}"


def test_explore_policy_is_optional_in_usage(capsys):
    with pytest.raises(SystemExit):
        main(["explore", "--help"])
    out = capsys.readouterr().out
    assert "[POLICY]" in out and "(default: assets/policies/LunarLander-v3)" in out


@pytest.mark.parametrize(("typo", "meant"), [("explre", "explore"), ("discovr", "discover"),
                                             ("study bild", "study build")])
def test_mistyped_command_suggests_the_real_one(typo, meant, capsys):
    assert main(typo.split()) == 2
    err = capsys.readouterr().err
    assert f"unknown command {typo!r}; did you mean {meant!r}?" in err
    assert "usage" not in err  # one line and a hint, not the whole help


def test_far_off_command_gets_no_guess():
    assert did_you_mean("zzzzzz") == ""


@pytest.mark.parametrize("args", [["study", "--help"], ["study", "-h"]])
def test_study_group_help(args, capsys):
    assert main(args) == 0
    out = capsys.readouterr().out
    for sub in ("build", "serve", "export", "analyze"):
        assert f"study {sub}" in out


def test_bare_study_lists_subcommands_and_fails(capsys):
    assert main(["study"]) == 2
    assert "study serve" in capsys.readouterr().out


def test_no_third_party_warning_noise(tmp_path):
    """box2d's SWIG DeprecationWarnings and friends say nothing to a user: not printed."""
    import subprocess
    import sys
    from pathlib import Path

    policy = Path(__file__).resolve().parents[1] / "assets" / "policies" / "LunarLander-v3"
    proc = subprocess.run([sys.executable, "-m", "ppa_viewer.cli", "collect", "--policy",
                           str(policy), "--out", str(tmp_path / "r"), "--steps", "40",
                           "--no-frames", "--no-progress"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "Warning" not in proc.stderr, proc.stderr


@pytest.mark.parametrize(("category", "message"), [
    (UserWarning, "Queued a PointCloudMessage on a closed connection (e.g. via a handle owned by "
                  "a disconnected client, or after the server stopped); it will never be delivered."),
    (DeprecationWarning, "builtin type SwigPyObject has no __module__ attribute"),
])
def test_known_third_party_noise_is_filtered(category, message):
    import warnings

    from ppa_viewer.cli import quiet_third_party_warnings

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("default")
        quiet_third_party_warnings()
        warnings.warn(message, category, stacklevel=1)
        warnings.warn("our own warning", UserWarning, stacklevel=1)
    assert [str(w.message) for w in seen] == ["our own warning"]
