"""The bottom layer every stage may import: units, project paths, data-file reading.

Nothing here knows of a stage. ``units`` holds the SI conversion factors used at the edges,
``files`` reads the project's TOML data files safely (bounded regular files only) and names
file and field in every error, ``paths`` the default data files of the project tree.
"""

from pipeline.common.files import TomlTable, checked_file, read_toml
from pipeline.common.findings import Finding
from pipeline.common.paths import PROJECT_ROOT
from pipeline.common.units import DEG, MM

__all__ = ["DEG", "Finding", "MM", "PROJECT_ROOT", "TomlTable", "checked_file", "read_toml"]
