"""Value types of the ``tlfm-rs`` command line: each parses one argument or raises
:class:`argparse.ArgumentTypeError` with a message naming what is wrong (argparse turns it into
the one-line error and exit status 2 of :mod:`tlfm_rs.cli`)."""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from tlfm_rs.scenario import MAX_DURATION_S


def number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return value


def non_negative(text: str) -> float:
    value = number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def positive(text: str) -> float:
    value = number(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def count(text: str) -> int:
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def positive_count(text: str, hint: str = "") -> int:
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1{hint}, got {text!r}")
    return value


def jobs(text: str) -> int:
    return positive_count(text, " (1 runs in this process)")


def max_payload() -> float:
    from tlfm_rs.plant import MAX_PAYLOAD_KG

    return float(MAX_PAYLOAD_KG)


def payload(text: str) -> float:
    value = number(text)
    top = max_payload()
    if not 0.0 <= value <= top:
        raise argparse.ArgumentTypeError(
            f"payload {value:g} kg is outside the supported range 0-{top:g} kg")
    return value


def duration(text: str) -> float:
    value = number(text)
    if not 1e-3 <= value <= MAX_DURATION_S:
        raise argparse.ArgumentTypeError(
            f"run length {value:g} s is outside the supported range 0.001-{MAX_DURATION_S:g} s")
    return value


def switch(text: str) -> tuple[float, float]:
    t_text, sep, kg_text = text.partition(":")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected T:KG (e.g. 4:0.457), got {text!r}")
    try:
        t_s = number(t_text)
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"switch time: {exc}") from None
    if t_s < 0:
        raise argparse.ArgumentTypeError(f"switch time must be >= 0 s, got {t_text!r}")
    return t_s, payload(kg_text)


def seeds(text: str) -> list[int]:
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts:
        raise argparse.ArgumentTypeError("expected a comma-separated list of seeds, e.g. 0,1,2")
    return list(dict.fromkeys(count(p) for p in parts))


def _json_or_word(text: str) -> Any:
    """A JSON value, or the stripped text when it is not one (a bare word: a string)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text.strip()  # e.g. backend=reference, sampling=mean


def setting(text: str) -> tuple[str, str, Any]:
    """``NAME.SETTING=VALUE`` (a JSON value; a bare word is taken as a string)."""
    lhs, sep, value_text = text.partition("=")
    name, dot, setting = lhs.partition(".")
    if not sep or not dot or not name.strip() or not setting.strip() or not value_text.strip():
        raise argparse.ArgumentTypeError(
            f"expected CONTROLLER.SETTING=VALUE (e.g. nampc.horizon_start=1), got {text!r}")
    return name.strip().lower(), setting.strip(), _json_or_word(value_text)


def key_value(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` (a JSON value; a bare word is taken as a string)."""
    key, sep, value_text = text.partition("=")
    if not sep or not key.strip() or not value_text.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (e.g. duration=40), got {text!r}")
    return key.strip(), _json_or_word(value_text)


def names(text: str) -> list[str]:
    names = [n.strip().lower() for n in text.split(",")]
    if not any(names):
        raise argparse.ArgumentTypeError("expected a comma-separated list of controller names")
    if not all(names):
        raise argparse.ArgumentTypeError(f"empty name in the list {text!r}")
    return list(dict.fromkeys(names))
