"""Build sdv's message packages (interfaces/*) into a virtual environment, from the
ROS 2 wheels alone: `python interfaces/build.py [--prefix VENV]`.

Why a script and not pip: rosidl interfaces are ament_cmake packages (generated C, type
supports and a Python extension per package), and no wheel of them exists; the venv root
is a usable ROS prefix (share/, lib/, include/, share/ament_index), so installing there
makes them importable and loadable with nothing else set (the ros_wheels_bootstrapper .pth
already puts $VENV/lib on LD_LIBRARY_PATH). pip does not know about them, so a recreated
venv loses them: the stamp file `$VENV/.sdv-interfaces` holds a hash of the sources and
a package is rebuilt when it differs (or when its Python module is missing).

tf2_msgs is built only where no tf2_msgs is importable (the wheels have none; a full ROS
install brings its own and wins). Facts this relies on: ../shared/ROS-NOTES.md, "Building
.msg interfaces from the wheels alone".
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
# the package folders here are not Python packages: do not let `tf2_msgs/` pass for one
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != HERE]
# build order: a package before the ones that use it
PACKAGES = ("tf2_msgs", "sdv_interfaces")
# the include dirs the manylinux-built message wheels baked into their exported cmake targets
MANYLINUX_PYTHON = "/opt/python/cp311-cp311/include/python3.11"
MANYLINUX_NUMPY = "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"


def source_hash(pkg: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(p for p in pkg.rglob("*") if p.is_file()):
        h.update(f.relative_to(pkg).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def read_stamp(prefix: Path) -> dict[str, str]:
    f = prefix / ".sdv-interfaces"
    if not f.is_file():
        return {}
    return dict(line.split(" ", 1) for line in f.read_text().split("\n") if " " in line)


def write_stamp(prefix: Path, stamps: dict[str, str]) -> None:
    (prefix / ".sdv-interfaces").write_text("".join(f"{k} {v}\n" for k, v in sorted(stamps.items())))


def installed_in(prefix: Path, name: str) -> bool:
    return (prefix / "share" / name / "package.xml").is_file()


def repoint_manylinux_includes(prefix: Path) -> int:
    """The message wheels' exported `*__rosidl_generator_py` targets name the build
    machine's Python and numpy headers; a package depending on them fails to compile
    until they name this environment's."""
    import numpy

    here_py, here_np = sysconfig.get_paths()["include"], numpy.get_include()
    changed = 0
    for f in (prefix / "share").glob("*/cmake/*__rosidl_generator_pyExport.cmake"):
        text = f.read_text()
        if MANYLINUX_PYTHON in text or MANYLINUX_NUMPY in text:
            f.write_text(text.replace(MANYLINUX_NUMPY, here_np).replace(MANYLINUX_PYTHON, here_py))
            changed += 1
    return changed


def build(pkg: Path, prefix: Path, jobs: int) -> None:
    env = dict(os.environ, CMAKE_PREFIX_PATH=str(prefix), AMENT_PREFIX_PATH=str(prefix))
    py = prefix / "bin" / "python"
    with tempfile.TemporaryDirectory(prefix=f"sdv-build-{pkg.name}-") as tmp:
        steps = [
            [
                "cmake",
                "-S",
                str(pkg),
                "-B",
                tmp,
                f"-DCMAKE_INSTALL_PREFIX={prefix}",
                "-DBUILD_TESTING=OFF",
                f"-DPython3_EXECUTABLE={py if py.exists() else sys.executable}",
                "-DCMAKE_BUILD_TYPE=Release",
            ],
            ["cmake", "--build", tmp, "-j", str(jobs)],
            ["cmake", "--install", tmp],
        ]
        for cmd in steps:
            r = subprocess.run(cmd, env=env, capture_output=True, text=True)
            if r.returncode != 0:
                tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-25:])
                raise SystemExit(f"interfaces: building {pkg.name} failed at `{' '.join(cmd[:2])}`:\n{tail}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--prefix", type=Path, default=Path(sys.prefix), help="the ROS prefix to install into (a venv root)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel compile jobs")
    ap.add_argument("--force", action="store_true", help="rebuild even when the stamp says the sources are unchanged")
    args = ap.parse_args(argv)
    prefix = args.prefix.resolve()
    if shutil.which("cmake") is None:
        raise SystemExit("interfaces: cmake is not on PATH (install cmake and a C/C++ compiler to build the messages)")
    stamps = read_stamp(prefix)
    repointed = False
    for name in PACKAGES:
        pkg = HERE / name
        digest = source_hash(pkg)
        if name == "tf2_msgs" and not installed_in(prefix, name) and importlib.util.find_spec("tf2_msgs") is not None:
            continue  # a ROS install's own tf2_msgs
        if not args.force and stamps.get(name) == digest and installed_in(prefix, name):
            continue
        t0 = time.monotonic()
        if not repointed:
            repoint_manylinux_includes(prefix)
            repointed = True
        build(pkg, prefix, args.jobs)
        stamps[name] = digest
        write_stamp(prefix, stamps)
        print(f"interfaces: built {name} into {prefix} in {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
