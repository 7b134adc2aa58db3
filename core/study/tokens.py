"""The study's secrets: the link signatures' key, the admin token (made, checked, judged)."""

from __future__ import annotations

import hashlib
import hmac
import os
import re
import secrets
from pathlib import Path

from core.errors import PPAError

LINK_SECRET = "link_secret"
"""``STUDY/link_secret``: the key of the links' signatures (never exported)."""


class InvalidInput(PPAError):
    """A participant's input was refused (nothing was stored)."""


def sign_pid(secret: bytes, pid: str) -> str:
    """The link signature of ``pid``: HMAC-SHA256 with the study's link secret, hex (32 digits)."""
    return hmac.new(secret, pid.encode(), hashlib.sha256).hexdigest()[:32]


def ensure_link_secret(study_root: Path) -> bytes:
    """``STUDY/link_secret`` (random, mode 0600), created if the study has none; its bytes."""
    path = Path(study_root) / LINK_SECRET
    if not path.exists():
        try:
            _write_secret(path, 32)
        except OSError as e:
            raise PPAError(f"cannot write the link secret {path}: {e.strerror or e}") from e
    return path.read_bytes().strip()


def _write_secret(path: Path, nbytes: int) -> None:
    """A random line at ``path`` (mode 0600 from the start), through a rename."""
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_urlsafe(nbytes) + "\n")
    os.replace(tmp, path)


ADMIN_TOKEN_BITS = 128
"""Entropy an admin token must carry at least (counted as its characters allow)."""


def admin_token_weakness(token: str) -> str | None:
    """Why ``token`` carries under :data:`ADMIN_TOKEN_BITS` bits (``None``: strong enough).

    A token of hex digits counts 4 bits a character (32 characters at least), any other
    token 6 bits (22 url-safe base64 characters at least); a token of one repeated
    character counts nothing.
    """
    if len(set(token)) < 2:
        return f"{len(token)} character(s), all the same" if token else "empty"
    bits = 4 if re.fullmatch(r"[0-9a-fA-F]+", token) else 6
    need = -(-ADMIN_TOKEN_BITS // bits)
    if len(token) < need:
        kind = "hex digits" if bits == 4 else "characters"
        return f"{len(token)} {kind}, under {ADMIN_TOKEN_BITS} bits"
    return None


def ensure_admin_token(study_root: Path) -> Path:
    """``STUDY/admin_token``, created (random, mode 0600) if the study has none.

    A study shipped in a repository carries no token; each installation makes its own on the
    first ``ppa study serve``. A study folder that cannot take the file is a
    :class:`PPAError` naming it.
    """
    path = Path(study_root) / "admin_token"
    if path.exists():
        if not path.is_file() or not os.access(path, os.R_OK):
            raise PPAError(f"admin token {path} is not a readable file")
        weak = admin_token_weakness(path.read_text(errors="replace").strip())
        if weak:
            raise PPAError(f"admin token {path} is too weak ({weak}); delete the file to have "
                           "a random one made, or write one of at least 22 url-safe base64 "
                           "or 32 hex characters")
        return path
    try:
        _write_secret(path, 24)
    except OSError as e:
        raise PPAError(f"cannot write the admin token {path}: {e.strerror or e}; make "
                       f"{study_root} writable, or write one random line to that file "
                       "yourself (mode 0600)") from e
    return path


def check_admin_token(study_root: Path, token: str | None) -> None:
    """Raise :class:`InvalidInput` unless ``token`` is the study's admin token."""
    expected = (Path(study_root) / "admin_token").read_text().strip()
    if not token or not hmac.compare_digest(expected.encode(), str(token).strip().encode()):
        raise InvalidInput("admin token is missing or wrong")
