"""What the example scenes share: range-checked flag types and the one-line report of a check.

Every example prints ``check NAME: measured=... expected=... tolerance=... (mode) -> ok|FAILED``
and exits with 0 when all its checks hold, 1 otherwise; the tests read those lines.
"""
import argparse

G = 9.81  # standard gravity [m/s^2]


def positive(text: str) -> float:
    """A flag value > 0."""
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return value


def count(text: str) -> int:
    """A flag value that is an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be an integer >= 1")
    return value


def report_check(name, measured, expected, tolerance, mode="relative") -> bool:
    """Print one check line and return whether it holds. mode: "relative" (|measured -
    expected| <= tolerance x |expected|), "at-most" (measured <= expected + tolerance) or
    "at-least" (measured >= expected - tolerance)."""
    if mode == "relative":
        ok = abs(measured - expected) <= tolerance * abs(expected)
    elif mode == "at-least":
        ok = measured >= expected - tolerance
    elif mode == "at-most":
        ok = measured <= expected + tolerance
    else:
        raise ValueError(f"mode={mode!r} must be relative, at-most or at-least")
    print(f"check {name}: measured={measured:.6g} expected={expected:.6g} "
          f"tolerance={tolerance:.3g} ({mode}) -> {'ok' if ok else 'FAILED'}")
    return ok
