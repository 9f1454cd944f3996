"""Write a wheelhouse: everything a vehicle computer needs to install the runtime and its service, with no network.

    python tools/wheelhouse.py --lock requirements-bridge.lock --bundle BUNDLE -o wheelhouse   # make wheelhouse

The folder holds the wheels of the runtime and the bridge extra at the lock's versions (each checked against the
lock's hashes as it is downloaded), the toolkit's own wheel and a bundle. On the vehicle, with no index:

    python3 -m venv venv && venv/bin/pip install --no-index --find-links wheelhouse 'linkvla-edge[bridge]'
    venv/bin/linkvla-run wheelhouse/bundle --image frame.jpg
    venv/bin/linkvla-run wheelhouse/bundle --zenoh --listen tcp/0.0.0.0:7447 --can socketcan:can0

--lock requirements-runtime.lock and --extra '' write the runtime's alone (no zenoh, CAN or ROS 2).

The wheels are for this interpreter and machine unless --pip-target names another (pip download's own
--python-version, --platform, --abi flags): the lock has the hashes of every platform's files.
"""

from __future__ import annotations

import argparse
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
INSTALL = "python3 -m venv venv && venv/bin/pip install --no-index --find-links {here} {spec}"


def install_spec(extra: str) -> str:
    """What pip installs from the wheelhouse: the toolkit, with the extra its lock holds."""
    return f"'linkvla-edge[{extra}]'" if extra else "linkvla-edge"


def _run(cmd: list[str]) -> None:
    print("+ " + shlex.join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def write_wheelhouse(out: Path, lock: Path, bundle: Path, pip_target: list[str], extra: str = "bridge") -> Path:
    if not (bundle / "bundle.json").is_file():
        raise FileNotFoundError(f"{bundle} is not a bundle (no bundle.json): pass the folder linkvla-export wrote")
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    _run([sys.executable, "-m", "pip", "download", "--quiet", "--require-hashes", "--no-deps", "--only-binary=:all:",
          *pip_target, "-r", str(lock), "-d", str(out)])
    _run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(out), str(ROOT)])
    shutil.copytree(bundle, out / "bundle")
    (out / "INSTALL.txt").write_text(
        f"{INSTALL.format(here='wheelhouse', spec=install_spec(extra))}\n"
        "venv/bin/linkvla-run wheelhouse/bundle --image frame.jpg\n"
        f"wheels: {lock.name} ({', '.join(pip_target) or 'for the interpreter that wrote it'})\n")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--lock", type=Path, default=ROOT / "requirements-bridge.lock",
                   help="the lock whose wheels it holds (default: the runtime's and the bridge's)")
    p.add_argument("--extra", default="bridge", help="the extra that lock holds, '' for none (default bridge)")
    p.add_argument("--bundle", type=Path, default=ROOT / "core" / "assets" / "default-bundle", help="bundle to include")
    p.add_argument("-o", "--out", type=Path, default=Path("wheelhouse"), help="the folder to write (replaced)")
    p.add_argument("--pip-target", default="", help="pip download flags for another machine, e.g. "
                   "'--python-version 3.11 --platform manylinux2014_aarch64'")
    args = p.parse_args(argv)
    try:
        out = write_wheelhouse(args.out, args.lock, args.bundle, shlex.split(args.pip_target), args.extra)
    except (FileNotFoundError, subprocess.CalledProcessError) as e:
        print(f"wheelhouse: {e}", file=sys.stderr)
        return 1
    wheels = sorted(p.name for p in out.glob("*.whl"))
    print(f"wrote {out}: {len(wheels)} wheels and bundle/; install with: "
          f"{INSTALL.format(here=out, spec=install_spec(args.extra))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
