"""Check that this interpreter's environment holds exactly a lock's packages: `python tools/check_lock.py LOCK`.

`make install` runs it after installing from the lock, so a .venv that drifted (a package beside the lock, one
missing, one at another version) fails its install instead of testing something else. pip and the project
itself are not in the lock: pip comes with the venv, the project is installed from the working tree.
Standard library only: it runs in the environment it checks.
"""

from __future__ import annotations

import re
import sys
from importlib import metadata
from pathlib import Path

PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)")  # a lock's requirement line: name==version \
NOT_LOCKED = {"pip", "linkvla-edge"}


def normalized(name: str) -> str:
    """The PEP 503 form of a distribution name: lower case, runs of -_. as one -."""
    return re.sub(r"[-_.]+", "-", name).lower()


def locked(text: str) -> dict[str, str]:
    """name -> version of every pin in a requirements lock (uv's or pip-tools' format, hashes on later lines)."""
    return {normalized(m[1]): m[2] for line in text.splitlines() if (m := PIN.match(line))}


def installed() -> dict[str, str]:
    return {normalized(d.metadata["Name"]): d.version for d in metadata.distributions()}


def differences(lock: dict[str, str], env: dict[str, str]) -> list[str]:
    """What stands between the environment and the lock, a line each; empty when they agree."""
    env = {k: v for k, v in env.items() if k not in NOT_LOCKED}
    out = [f"{name}: locked {version}, installed {env[name]}" for name, version in sorted(lock.items())
           if name in env and env[name] != version]
    out += [f"{name}: locked {version}, not installed" for name, version in sorted(lock.items()) if name not in env]
    out += [f"{name}: installed {version}, not in the lock" for name, version in sorted(env.items()) if name not in lock]
    return out


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python tools/check_lock.py LOCK", file=sys.stderr)
        return 2
    lock = locked(Path(args[0]).read_text())
    if not lock:
        print(f"check_lock: {args[0]} pins no package (expected lines like name==1.2.3)", file=sys.stderr)
        return 2
    if problems := differences(lock, installed()):
        print(f"check_lock: {sys.prefix} is not {args[0]}:\n  " + "\n  ".join(problems) +
              "\nrecreate it from the lock (make clean install)", file=sys.stderr)
        return 1
    print(f"check_lock: {sys.prefix} holds exactly the {len(lock)} packages of {args[0]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
