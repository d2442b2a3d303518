"""Where an installed package's data files are: its ``share/<package>/`` folder in the ament index.

Every package under ``src/`` installs its data files (package.xml, the DDS profile, parameter
files, the paper's tables) with setup.py's ``data_files`` into ``<prefix>/share/<package>/`` and
registers itself in ``<prefix>/share/ament_index/resource_index/packages/``. The prefixes searched
are those of ``AMENT_PREFIX_PATH`` first (a colcon overlay sourced with ``install/setup.bash``,
through ``ament_index_python``), then this interpreter's own prefix (the venv that pip and
``scripts/setup.sh`` install into, where nothing sets ``AMENT_PREFIX_PATH``). Nothing here looks
at the source tree: a file is found where it was installed, or not at all.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

_INDEX = Path("share") / "ament_index" / "resource_index" / "packages"


def _ament_share(package: str) -> Path | None:
    """``ament_index_python.get_package_share_directory`` over ``AMENT_PREFIX_PATH``, or None."""
    if not os.environ.get("AMENT_PREFIX_PATH"):
        return None
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:  # no ROS 2 Python installed: the venv's prefix below is all there is
        return None
    try:
        return Path(get_package_share_directory(package, print_warning=False))
    except PackageNotFoundError:
        return None


def package_share(package: str) -> Path:
    """The ``share/<package>`` folder of an installed package.

    Parameters
    ----------
    package : str
        The ROS package name (``"ncs_bringup"``).

    Returns
    -------
    pathlib.Path
        ``<prefix>/share/<package>`` of the first prefix that has ``package`` in its ament index.

    Raises
    ------
    FileNotFoundError
        No prefix searched has the package; the message names the prefixes.
    """
    found = _ament_share(package)
    if found is not None:
        return found
    prefix = Path(sys.prefix)
    if (prefix / _INDEX / package).is_file():
        return prefix / "share" / package
    searched = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p] + [str(prefix)]
    raise FileNotFoundError(f"package {package}: expected it installed in the ament index of one of "
                            f"{searched} (run 'bash scripts/setup.sh', or source a colcon overlay's "
                            f"install/setup.bash), got none")


def package_file(package: str, *parts: str) -> Path:
    """A data file installed in ``share/<package>/`` (``package_file("ncs_bringup", "dds", "x.xml")``).

    Raises
    ------
    FileNotFoundError
        The package is not installed, or has no such file; the message names the path.
    """
    path = package_share(package).joinpath(*parts)
    if not path.is_file():
        raise FileNotFoundError(f"{package}: expected the installed data file {path}, got none "
                                f"(is it in {package}'s setup.py data_files?)")
    return path
