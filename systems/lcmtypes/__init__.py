"""LCM message types of wbil's network operator source, and their default channels.

The ``.lcm`` files beside this module define the messages; ``wbil_lcm/`` is the
Python that ``lcm-gen`` makes from them, committed so that a plain
``pip install -e .`` can import it (``wbil.systems.lcmtypes.wbil_lcm``). After
editing a ``.lcm`` file, regenerate with::

    python -m wbil.systems.lcmtypes

tests/systems/test_lcm_tablis_source.py checks that the committed code matches.
The same ``.lcm`` files generate C/C++/Java bindings for a device's side
(``lcm-gen -x operator_state_t.lcm operator_feedback_t.lcm``).

- ``operator_state_t`` (device -> wbil) on ``OPERATOR_STATE_CHANNEL``;
- ``operator_feedback_t`` (wbil -> device) on ``OPERATOR_FEEDBACK_CHANNEL``.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

# Default LCM channels (docs/operator_sources.md).
OPERATOR_STATE_CHANNEL = "WBIL_OPERATOR_STATE"
OPERATOR_FEEDBACK_CHANNEL = "WBIL_OPERATOR_FEEDBACK"

LCMTYPES_DIR = Path(__file__).resolve().parent
LCM_FILES = ("operator_state_t.lcm", "operator_feedback_t.lcm")
# The package name declared in the .lcm files (a subpackage of this one).
LCM_PACKAGE = "wbil_lcm"


def FindLcmGen() -> str | None:
    """The ``lcm-gen`` executable (on PATH or beside this Python), or None."""
    found = shutil.which("lcm-gen")
    if found:
        return found
    beside = Path(sys.executable).parent / "lcm-gen"
    return str(beside) if beside.exists() else None


def GenerateLcmTypes(output_dir: str | Path = LCMTYPES_DIR) -> Path:
    """Runs ``lcm-gen --python`` on LCM_FILES into ``output_dir``; returns the package folder
    (``output_dir/wbil_lcm``). Raises RuntimeError when lcm-gen is missing or fails."""
    lcm_gen = FindLcmGen()
    if lcm_gen is None:
        raise RuntimeError("lcm-gen not found (it comes with `pip install lcm`)")
    output_dir = Path(output_dir)
    command = [lcm_gen, "--python", "--ppath", str(output_dir), *[str(LCMTYPES_DIR / name) for name in LCM_FILES]]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"lcm-gen failed: {result.stdout}{result.stderr}")
    return output_dir / LCM_PACKAGE
