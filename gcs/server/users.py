"""Who may watch and who may act: roles, the people a users file names, and their tokens.

Two roles. A **viewer** reads: the dashboard's views, the REST API's read routes. An
**operator** also acts: every action route, the dashboard's controls once unlocked.
On loopback the read-only views stay open, as they always were; a station serving the
network (``gcs.server.front``) asks every request for a viewer or an operator token.

Tokens, wherever they come from, are random (``gcs.server.auth.new_token``: 192 bits)
and held as their SHA-256 only. A slow password hash protects secrets a person chose,
which can be guessed; a 192-bit random token cannot be found from its SHA-256 by any
search, so the fast hash loses nothing and a request pays microseconds, not the tens of
milliseconds a KDF would cost on every REST poll. Tokens are compared digest against
digest in constant time, each known digest every time.

Where tokens come from (``Credentials``):

- the operator token of the settings (``operator_token`` / ``operator_token_file``, or
  made for the run), an operator without a name;
- the run's viewer token (made at start and printed when the station serves the
  network), a viewer without a name;
- the **users file** (``users_file``, default ``<state_dir>/users.toml``): people by
  name, each with a role and the SHA-256 of their token. ``gcs users add NAME --role
  viewer|operator`` makes a person's token, prints it once and keeps only its hash;
  ``gcs users list``, ``gcs users remove NAME``. A running station reads the file again
  when it changes (at most once a second), so a person added or removed counts at once.

The operator log names a person as ``rest:<name>@<address>`` or
``dashboard:<name>@<address>#<tab>``; a token without a name as its role.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import re
import threading
import time
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

VIEWER, OPERATOR = "viewer", "operator"
ROLES = (VIEWER, OPERATOR)
NAME_PATTERN = re.compile(r"^[A-Za-z0-9._-]{1,32}$")
"""A person's name: what the operator log can carry as it is (as ``X-Operator``)."""
USERS_FILE = "users.toml"
RELOAD_EVERY_S = 1.0


class UsersError(ValueError):
    """A users file or an entry that cannot be used (one clear line)."""


def token_digest(token: str) -> str:
    """The SHA-256 (hex) a token is kept as."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class Person:
    """Who a token belongs to: ``name`` (None: the settings' operator token or the run's
    viewer token) and ``role``."""

    name: str | None
    role: str

    @property
    def can_act(self) -> bool:
        return self.role == OPERATOR

    @property
    def label(self) -> str:
        """``anna`` for a named person, else the role (``operator``, ``viewer``)."""
        return self.name or self.role

    def describe(self) -> str:
        """``anna (viewer)``; ``the operator token``."""
        return f"{self.name} ({self.role})" if self.name else f"the {self.role} token"


@dataclass(frozen=True)
class UserRecord:
    """One person of a users file: name, role, the SHA-256 of their token, when added."""

    name: str
    role: str
    token_sha256: str
    added: str = ""

    def __post_init__(self) -> None:
        if not NAME_PATTERN.match(self.name):
            raise UsersError(f"a user's name must be 1-32 of A-Z a-z 0-9 . _ -, got "
                             f"{self.name!r}")
        if self.role not in ROLES:
            raise UsersError(f"user {self.name}: role must be viewer or operator, got "
                             f"{self.role!r}")
        if not re.fullmatch(r"[0-9a-f]{64}", self.token_sha256):
            raise UsersError(f"user {self.name}: token_sha256 must be 64 lower-case hex "
                             "characters")


def read_users(path: Path) -> list[UserRecord]:
    """The people of a users file ([] when it does not exist); UsersError when it is not
    valid or names someone twice."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        return []
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise UsersError(f"users file {path}: cannot read it ({exc})") from None
    entries = data.get("user", [])
    if not isinstance(entries, list) or set(data) - {"user"}:
        raise UsersError(f"users file {path}: expected only [[user]] tables")
    out: list[UserRecord] = []
    for entry in entries:
        if not isinstance(entry, dict):
            raise UsersError(f"users file {path}: each [[user]] is a table")
        unknown = set(entry) - {"name", "role", "token_sha256", "added"}
        if unknown:
            raise UsersError(f"users file {path}: unknown keys {', '.join(sorted(unknown))}")
        try:
            record = UserRecord(str(entry["name"]), str(entry["role"]),
                                str(entry["token_sha256"]), str(entry.get("added", "")))
        except KeyError as exc:
            raise UsersError(f"users file {path}: a [[user]] has no {exc.args[0]}") from None
        except UsersError as exc:
            raise UsersError(f"users file {path}: {exc}") from None
        if any(r.name == record.name for r in out):
            raise UsersError(f"users file {path}: {record.name} is named twice")
        out.append(record)
    return out


def write_users(path: Path, records: Iterable[UserRecord]) -> None:
    """Write the users file (readable by its owner only; replaced atomically)."""
    path = Path(path)
    lines = ["# gcs station users: who may watch (viewer) and act (operator).",
             "# Tokens are kept as their SHA-256 only; `gcs users add NAME` makes one.", ""]
    for r in records:
        # names, roles, digests and ISO times hold no character TOML needs escaped
        lines += ["[[user]]", f'name = "{r.name}"', f'role = "{r.role}"',
                  f'token_sha256 = "{r.token_sha256}"', f'added = "{r.added}"', ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as out:
        out.write("\n".join(lines))
    os.replace(tmp, path)


def add_user(path: Path, name: str, role: str) -> str:
    """Add ``name`` with ``role`` to the users file (made if missing) and return their
    new token, which is kept nowhere; UsersError if the name is taken."""
    from gcs.server.auth import new_token

    records = read_users(path)
    if any(r.name == name for r in records):
        raise UsersError(f"{name} is in {path} already (gcs users remove {name} first)")
    token = new_token()
    record = UserRecord(name, role, token_digest(token),
                        time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    write_users(path, [*records, record])
    return token


def remove_user(path: Path, name: str) -> bool:
    """Remove ``name`` from the users file; whether they were there."""
    records = read_users(path)
    kept = [r for r in records if r.name != name]
    if len(kept) == len(records):
        return False
    write_users(path, kept)
    return True


class Credentials:
    """Every token the station accepts and whose it is (module docstring); thread-safe.

    ``identify(token)`` is the Person or None; ``key_of(person)`` and ``by_key(key)`` let
    a browser's cookie name a person and be checked against that person's current token
    (``gcs.server.front.BrowserAdmission``)."""

    def __init__(self, operator_token: str, viewer_token: str | None = None,
                 users_file: Path | None = None, reload_s: float = RELOAD_EVERY_S) -> None:
        from gcs.server.auth import check_token_strength

        builtin = [(Person(None, OPERATOR), token_digest(check_token_strength(operator_token)))]
        if viewer_token:
            builtin.append((Person(None, VIEWER), token_digest(check_token_strength(
                viewer_token))))
        self._builtin = builtin
        self.users_file = Path(users_file) if users_file is not None else None
        self.reload_s = float(reload_s)  # how often the file's stamp is looked at
        self._lock = threading.Lock()
        self._people: list[tuple[Person, str]] = []
        self._stamp: tuple[float, int] | None = None
        self._checked = -1e9
        self.load_error: str | None = None
        if self.users_file is not None:
            self._people = self._read()  # a bad file at start-up: UsersError, refused

    def _read(self) -> list[tuple[Person, str]]:
        records = read_users(self.users_file)
        try:
            st = self.users_file.stat()
            self._stamp = (st.st_mtime, st.st_size)
        except OSError:
            self._stamp = None
        return [(Person(r.name, r.role), r.token_sha256) for r in records]

    def _refresh(self) -> list[tuple[Person, str]]:
        with self._lock:
            now = time.monotonic()
            if self.users_file is not None and now - self._checked >= self.reload_s:
                self._checked = now
                try:
                    st = self.users_file.stat()
                    stamp = (st.st_mtime, st.st_size)
                except OSError:
                    stamp = None
                if stamp != self._stamp:
                    try:
                        self._people = self._read()
                        self.load_error = None
                    except UsersError as exc:  # keep the people last read; say why
                        self.load_error = str(exc)
            return [*self._builtin, *self._people]

    def people(self) -> list[Person]:
        """The named people the users file holds now."""
        return [p for p, _ in self._refresh() if p.name is not None]

    def identify(self, token: str | None) -> Person | None:
        """Whose ``token`` is (None: nobody's); every digest is compared, in constant time."""
        if not token or not isinstance(token, str):
            return None
        presented = token_digest(token).encode()
        found = None
        for person, digest in self._refresh():
            if hmac.compare_digest(presented, digest.encode()) and found is None:
                found = person
        return found

    @staticmethod
    def key_of(person: Person) -> str:
        """A person's key in a cookie: their name, or ``~role`` for a token without one."""
        return person.name if person.name is not None else f"~{person.role}"

    def by_key(self, key: str) -> tuple[Person, str] | None:
        """(person, their token's digest) for a cookie's key; None when gone."""
        for person, digest in self._refresh():
            if self.key_of(person) == key:
                return person, digest
        return None
