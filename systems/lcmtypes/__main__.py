"""Regenerates wbil_lcm/ from the .lcm files: ``python -m wbil.systems.lcmtypes``."""

from wbil.systems.lcmtypes import GenerateLcmTypes

if __name__ == "__main__":
    print(f"generated {GenerateLcmTypes()}")
