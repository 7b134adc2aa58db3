"""Signed participant links: ``?pid=ID&sig=HMAC`` (``ppa study links``).

A study that signs its links (``[participants] signed_links``) accepts a link's id only with
its signature, an HMAC-SHA256 of the id under ``STUDY/link_secret``
(:func:`core.study.session.sign_pid`): a stranger cannot make up an id, nor take another
participant's. The secret stays in the study folder; no export contains it.
"""

from __future__ import annotations

import csv
import io
import re
import secrets
from pathlib import Path
from urllib.parse import urlencode

from core.errors import PPAError
from core.io import atomic_write_bytes
from core.study.config import ParticipantSpec, StudyLinksConfig
from core.study.session import _PID_RE, ensure_link_secret, sign_pid
from core.study.studydir import CONFIG_FILE


def parse_ids(ids: str, count: int = 0) -> list[str]:
    """``P001..P040`` (a range, the digits' width kept), ``a,b,c``, or ``count`` random ids."""
    ids = ids.strip()
    if not ids:
        if count <= 0:
            raise PPAError("give --ids (P001..P040 or a,b,c) or --count N")
        return [f"p{secrets.token_hex(6)}" for _ in range(count)]
    m = re.fullmatch(r"([A-Za-z_-]*)([0-9]+)\.\.\1([0-9]+)", ids)
    if m:
        prefix, lo, hi = m.group(1), m.group(2), m.group(3)
        if int(hi) < int(lo):
            raise PPAError(f"--ids {ids}: the range ends before it starts")
        out = [f"{prefix}{i:0{len(lo)}d}" for i in range(int(lo), int(hi) + 1)]
    else:
        out = [i.strip() for i in ids.split(",") if i.strip()]
    bad = [i for i in out if not _PID_RE.fullmatch(i)]
    if bad:
        raise PPAError(f"id {bad[0][:40]!r} is not 1-64 letters, digits, _ "
                       "or -")
    if len(set(out)) != len(out):
        raise PPAError("--ids lists an id twice")
    return out


def signed_link(base_url: str, secret: bytes, pid: str, param: str = "pid") -> str:
    """``base_url?pid=ID&sig=...`` (``param``: the study's id parameter)."""
    sep = "&" if "?" in base_url else "?"
    return base_url + sep + urlencode({param: pid, "sig": sign_pid(secret, pid)})


def links_cli(cfg: StudyLinksConfig) -> str:
    """``ppa study links``: a CSV ``pid,link``."""
    if not cfg.base_url.startswith(("https://", "http://")):
        raise PPAError(f"--base-url must be an http(s):// URL, got "
                       f"{cfg.base_url!r}")
    if not Path(cfg.study).is_dir():
        raise PPAError(f"no study directory {cfg.study}")
    ids = parse_ids(cfg.ids, cfg.count)
    config = Path(cfg.study) / CONFIG_FILE
    flow = ParticipantSpec.from_toml(config) if config.is_file() else ParticipantSpec()
    param = flow.link_params()["pid"]
    secret = ensure_link_secret(cfg.study)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["pid", "link"])
    for pid in ids:
        w.writerow([pid, signed_link(cfg.base_url, secret, pid, param)])
    out = cfg.out or Path(cfg.study) / "links.csv"
    atomic_write_bytes(out, buf.getvalue().encode())
    return f"{len(ids)} signed links written to {out}"
