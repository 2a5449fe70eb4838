"""DeepCAVE dashboard config for `make deepcave`: opens on the study's SMAC folders, all runs selected.

DeepCAVE loads this file with ``deepcave --config <this file>`` (a class named ``Config`` derived from
``deepcave.config.Config``). The Makefile sets DEEPCAVE_WORKDIR (data/<scale>/smac), DEEPCAVE_CACHE
(data/<scale>/deepcave/cache), DEEPCAVE_PORT, and PYTHONPATH=deepcave/ (DeepCAVE imports the file as
``dashboard.growlib_config``: the parent folder's name, then the file's).

DeepCAVE 1.4.1 ignores ``DEFAULT_WORKING_DIRECTORY``: the server starts in the meta cache's
``working_dir`` (``CACHE_DIR/meta.json``), else the current directory. So the cache goes under the scale's
data folder, ``META_DEFAULT`` names the study's SMAC folder and its run folders, and the Makefile
removes ``meta.json`` before each start.
"""

import os
from pathlib import Path

from deepcave.config import Config as _DeepCAVEConfig

_WORKDIR = Path(os.environ.get("DEEPCAVE_WORKDIR", Path.cwd() / "data" / "small" / "smac")).resolve()


def _run_folders(root: Path) -> list:
    """SMAC 2 run folders (<experiment>/<approach>/<seed>/ with runhistory.json and configspace.json)."""
    return sorted(str(p.parent) for p in root.glob("*/*/*/runhistory.json") if (p.parent / "configspace.json").exists())


class Config(_DeepCAVEConfig):
    TITLE = "DeepCAVE: growlib"
    DASH_PORT = int(os.environ.get("DEEPCAVE_PORT", "8050"))
    DASH_ADDRESS = os.environ.get("DEEPCAVE_ADDRESS", "127.0.0.1")
    # REDIS_PORT stays DeepCAVE's default 6379: its start.sh starts redis-server on the DEFAULT config's port.
    META_DEFAULT = {"working_dir": str(_WORKDIR), "selected_run_paths": _run_folders(_WORKDIR), "groups": {}}

    @property
    def DEFAULT_WORKING_DIRECTORY(self) -> Path:
        return _WORKDIR

    @property
    def CACHE_DIR(self) -> Path:
        return Path(os.environ.get("DEEPCAVE_CACHE", _WORKDIR.parent / "deepcave" / "cache")).resolve()
