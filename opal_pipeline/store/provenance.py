"""Which code made something: opal-pipe's version and the git commit it runs from.

Every manifest records it (`made_by`), and so do the tracker's tags; it is recorded, never
hashed into stage keys (see ARCHITECTURE.md: a commit changes no output, a stage version does).
"""

from __future__ import annotations

import getpass
import subprocess
from functools import lru_cache
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parents[2]


@lru_cache(maxsize=1)
def git_commit() -> tuple[str, bool]:
    """(commit, dirty) of the checkout opal-pipe runs from: ('', False) outside a git checkout;
    dirty when tracked files have uncommitted changes."""
    try:
        head = subprocess.run(["git", "-C", str(PACKAGE_ROOT), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(PACKAGE_ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "", False
    return head, bool(dirty)


def commit_label() -> str:
    """The commit as one string: 'abc123...', 'abc123...+dirty', or 'unknown' outside git."""
    commit, dirty = git_commit()
    return (commit + ("+dirty" if dirty else "")) if commit else "unknown"


def made_by() -> dict[str, str]:
    """{"version": opal-pipe's version, "commit": commit_label()}: what a manifest records,
    as read when this module was first imported (the code a process runs is the code it
    loaded at its start, not whatever the checkout holds when an artifact is published)."""
    return dict(_AT_IMPORT)


def older_than_this(recorded: dict | None) -> str | None:
    """Why an artifact's `made_by` differs from the running code ('made by 0.2.0 at abc123'),
    or None when it is the same. Informational: the key decides reuse, not this."""
    if not recorded:
        return "made by an older opal-pipe (no made_by recorded)"
    here = made_by()
    if recorded.get("version") == here["version"] and recorded.get("commit") == here["commit"]:
        return None
    return f"made by {recorded.get('version', '?')} at {str(recorded.get('commit', '?'))[:12]}"


@lru_cache(maxsize=1)
def package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("opal-pipe")
    except PackageNotFoundError:
        return "unknown"


def user() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):  # no passwd entry (some containers)
        return "unknown"


_AT_IMPORT = {"version": package_version(), "commit": commit_label()}
