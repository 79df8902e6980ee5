"""Seed lists as the command line and campaign files write them: ``"0"``, ``"0-9"``,
``"0,3,5-7"`` (ranges inclusive)."""

from __future__ import annotations

import re

from firmware_sim.config.errors import ConfigError


def parse_seeds(text: str) -> list[int]:
    """Parse a seed list such as ``"0"``, ``"0-9"`` or ``"0,3,5-7"`` (ranges inclusive).

    Raises :class:`ConfigError` (key ``--seeds``) on anything else, or on an empty or duplicated
    list.
    """
    seeds: list[int] = []
    for part in str(text).split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if m is not None and m.group(2) is not None and int(m.group(2)) < int(m.group(1)):
            lo, hi = m.group(1), m.group(2)
            raise ConfigError(
                "--seeds",
                "seeds",
                f"got {text!r}: the range {lo}-{hi} runs backwards",
                f"the lower seed first, {hi}-{lo}",
            )
        if m is None:
            raise ConfigError(
                "--seeds", "seeds", f"got {text!r}", 'integers >= 0 and ranges, e.g. "0-9" or "0,3"'
            )
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        seeds.extend(range(lo, hi + 1))
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise ConfigError(
            "--seeds", "seeds", f"got {text!r}", "distinct integers >= 0, e.g. 0-9 or 0,3,5-7"
        )
    return seeds
