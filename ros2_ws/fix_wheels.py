"""Apply the two fixes the ROS 2 Kilted PyPI wheels need before colcon can build interfaces on them.

1. The exported CMake files ``<venv>/share/*/cmake/*__rosidl_generator_pyExport.cmake`` hard-code the
   wheel builder's Python include dir and numpy include dir (``/opt/python/cp311-cp311/...``); an
   interface package with ``DEPENDENCIES`` fails at CMake generate until they point at this Python's.
2. colcon chains an underlay into ``install/setup.bash`` only when the prefix has ``local_setup.*``;
   the venv has none, so a fresh shell would lose the venv's packages from the ament index. We write
   a small ``local_setup.{sh,bash}`` at the venv root that prepends the venv to the prefix paths.

Idempotent: run it after every install.  Usage: ``python fix_wheels.py VENV``.
"""

from __future__ import annotations

import re
import sys
import sysconfig
from pathlib import Path

BUILDER_PY_INCLUDE = re.compile(r"/opt/python/cp3\d+-cp3\d+/include/python3\.\d+")
BUILDER_NUMPY_INCLUDE = re.compile(
    r"/opt/python/cp3\d+-cp3\d+/lib/python3\.\d+/site-packages/numpy/(?:_core|core)/include"
)

LOCAL_SETUP = """\
# Written by ros2_ws/fix_wheels.py: lets colcon's setup scripts chain this venv as an ament prefix.
_qp_prefix="{prefix}"
case ":${{AMENT_PREFIX_PATH:-}}:" in
  *":$_qp_prefix:"*) ;;
  *) export AMENT_PREFIX_PATH="$_qp_prefix${{AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}}" ;;
esac
case ":${{CMAKE_PREFIX_PATH:-}}:" in
  *":$_qp_prefix:"*) ;;
  *) export CMAKE_PREFIX_PATH="$_qp_prefix${{CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}}" ;;
esac
unset _qp_prefix
"""


def patch_cmake_exports(venv: Path) -> int:
    """Point the wheels' rosidl Python exports at this interpreter; return how many files changed."""
    import numpy

    py_include = sysconfig.get_paths()["include"]
    numpy_include = numpy.get_include()
    if not Path(py_include, "Python.h").is_file():
        raise SystemExit(
            f"fix_wheels: Python headers missing at {py_include}: install python3-dev for this Python"
        )
    changed = 0
    for path in sorted(venv.glob("share/*/cmake/*.cmake")):
        text = path.read_text(encoding="utf-8")
        if "/opt/python/" not in text:
            continue
        new = BUILDER_NUMPY_INCLUDE.sub(numpy_include, text)
        new = BUILDER_PY_INCLUDE.sub(py_include, new)
        if new != text:
            path.write_text(new, encoding="utf-8")
            changed += 1
    return changed


def write_local_setup(venv: Path) -> None:
    """Write ``local_setup.sh`` and ``local_setup.bash`` at the venv root (same POSIX content)."""
    content = LOCAL_SETUP.format(prefix=str(venv.resolve()))
    for name in ("local_setup.sh", "local_setup.bash"):
        target = venv / name
        if not target.exists() or target.read_text(encoding="utf-8") != content:
            target.write_text(content, encoding="utf-8")


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: fix_wheels.py VENV", file=sys.stderr)
        return 2
    venv = Path(argv[1])
    if not (venv / "share" / "ament_index").is_dir():
        print(f"fix_wheels: {venv} holds no ament index: the ROS wheels are not installed there",
              file=sys.stderr)
        return 1
    patch_cmake_exports(venv)
    write_local_setup(venv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
