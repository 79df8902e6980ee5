"""quadftc vehicle side: the paper's plant (``model``), flight-control software (``fcs``) and the
deterministic closed-loop stepper (``sim``)."""

__version__ = "0.1.0"
