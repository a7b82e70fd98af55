"""argparse value types shared by the command line's parsers: one clear error line each."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def number(check: Callable[[float], bool], requirement: str) -> Callable[[str], float]:
    """An argparse type: a finite float that passes ``check``, else one clear error.

    Parameters
    ----------
    check : callable
        ``check(value) -> bool`` on the parsed float.
    requirement : str
        What the value must be, for the message ("a positive number").

    Returns
    -------
    callable
        The parser of one command-line value.
    """

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value) or not check(value):
            raise argparse.ArgumentTypeError(f"{text!r} must be {requirement}")
        return value

    return parse


def count(low: int, high: int) -> Callable[[str], int]:
    """An argparse type: an integer in [low, high], else one clear error.

    Parameters
    ----------
    low, high : int
        Inclusive bounds.

    Returns
    -------
    callable
        The parser of one command-line value.
    """

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text!r} must be an integer in [{low}, {high}]")
        return value

    return parse
