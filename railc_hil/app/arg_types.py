"""argparse types for the commands' counts and durations: a bad value becomes argparse's own
one-line error (exit 2) naming the option, before anything runs."""

from __future__ import annotations

import argparse
import math


def positive_int(text: str) -> int:
    """A count, a run id or a size: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number >= 1")
    return value


def positive_float(text: str) -> float:
    """A duration: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        value = 0.0
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"{text!r} is not a number > 0")
    return value
