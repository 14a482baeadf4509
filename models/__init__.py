"""wbil.models: robot and task-object model files (SDFormat) and the package map.

Model files are addressed with ``package://wbil/...`` URIs; the package root is
this folder (it holds ``package.xml``).
"""

from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parent


def AddWbilPackage(package_map):
    """Registers the ``wbil`` package (this folder) in a Drake PackageMap."""
    if not package_map.Contains("wbil"):
        package_map.Add("wbil", str(MODELS_DIR))
    return package_map
