"""The truth side of the simulation: airframe, dynamics (eq. 1/15), Von Karman wind, faults and
sensors. Pure maths: nothing here does I/O or imports ``link``."""
