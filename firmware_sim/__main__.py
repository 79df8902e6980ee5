"""``python -m firmware_sim``: the same as ``quadftc vehicle`` (see firmware_sim/vehicle.py)."""

import sys

from firmware_sim.vehicle import main

if __name__ == "__main__":
    sys.exit(main())
