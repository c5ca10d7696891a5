"""The API's bearer token: from the environment, else a token file, else generated once.

Order: ``WORKSTATION_TOKEN`` (the token itself); else the file ``WORKSTATION_TOKEN_FILE``
(default ``~/.config/sdm-workstation/token``) if it exists; else a new
``secrets.token_urlsafe(32)`` written to that file with user-only permissions (0600, folder
0700). A token file that group or others may read (or write) is refused: ``TokenError`` says
which mode it has and how to fix it. The token moves the robot: never print it into a log.
"""

from __future__ import annotations

import os
import secrets
import stat
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

ENV_TOKEN = "WORKSTATION_TOKEN"
ENV_TOKEN_FILE = "WORKSTATION_TOKEN_FILE"
DEFAULT_TOKEN_FILE = Path("~/.config/sdm-workstation/token")
#: Shortest token accepted from the environment or a file (characters).
MIN_TOKEN_LEN = 16


class TokenError(RuntimeError):
    """The configured token is unusable (too short, unreadable file)."""


@dataclass(frozen=True)
class TokenSource:
    """The token and where it came from (``env``, ``file`` or ``generated``)."""

    token: str
    origin: str
    path: Path | None = None

    @property
    def created(self) -> bool:
        return self.origin == "generated"


def _checked(token: str, where: str) -> str:
    token = token.strip()
    if len(token) < MIN_TOKEN_LEN or any(c.isspace() for c in token):
        raise TokenError(f"the token from {where} must be ≥ {MIN_TOKEN_LEN} characters without spaces")
    return token


def load_or_create_token(environ: Mapping[str, str] | None = None) -> TokenSource:
    """Find the token (see the module docstring); creates the token file if there is none."""
    env = os.environ if environ is None else environ
    if env.get(ENV_TOKEN):
        return TokenSource(_checked(env[ENV_TOKEN], ENV_TOKEN), "env")
    path = Path(env.get(ENV_TOKEN_FILE) or DEFAULT_TOKEN_FILE).expanduser()
    if path.exists():
        try:
            mode = stat.S_IMODE(path.stat().st_mode)
            if mode & 0o077:
                raise TokenError(
                    f"the token file {path} may be read by group or others (mode {mode:04o}): chmod 600 {path}"
                )
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise TokenError(f"cannot read the token file {path}: {exc}") from None
        return TokenSource(_checked(text, str(path)), "file", path)
    token = secrets.token_urlsafe(32)
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(token + "\n")
    os.chmod(path, 0o600)
    return TokenSource(token, "generated", path)
