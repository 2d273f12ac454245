"""Term names of the polynomial NARMAX models: the one parser of the Python layer.

A *factor* is a lagged signal raised to a power, ``signal(t - lag) ** power``, written
``y1[k-1]``, ``dy2[k-3]``, ``u1[k-2]^2`` or ``e1[k-1]`` (1-based channels; ``y`` output,
``dy`` output increment, ``u`` input, ``e`` a-priori prediction error); a *term* is a product of
factors joined by ``*`` (the empty product is the constant ``"1"``).  The compiled core parses
the same grammar when it builds a structure; this module parses names for the numpy twins and
for the code that reads an identified model's terms.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

from tlfm_rs.errors import SettingError

__all__ = [
    "Factor",
    "Term",
    "canonical_term",
    "canonical_terms",
    "linear_factor",
    "parse_term",
    "term_name",
]

_FACTOR_RE = re.compile(r"^(dy|y|u|e)(\d+)\[k-(\d+)\](?:\^(\d+))?$")


@dataclass(frozen=True)
class Factor:
    """One lagged signal raised to a power: ``signal_channel(t - lag) ** power``.

    Attributes
    ----------
    kind : {"y", "dy", "u", "e"}
        Output, output increment, input or prediction error.
    channel : int
        0-based channel (output index for y/dy/e, input index for u).
    lag : int
        Delay in model samples, >= 1.
    power : int
        Exponent, >= 1.
    """

    kind: str
    channel: int
    lag: int
    power: int

    @property
    def name(self) -> str:
        """Canonical spelling, e.g. ``"u2[k-1]^2"`` (power 1 is not written)."""
        text = f"{self.kind}{self.channel + 1}[k-{self.lag}]"
        return text if self.power == 1 else f"{text}^{self.power}"

    @property
    def reach(self) -> int:
        """How far back this factor reads: ``lag``, or ``lag + 1`` for an increment."""
        return self.lag + 1 if self.kind == "dy" else self.lag


Term = tuple[Factor, ...]


def term_name(term: Term) -> str:
    """Canonical name of a term: factor names joined by ``*``, or ``"1"`` for the constant."""
    return "*".join(f.name for f in term) if term else "1"


_KIND_RANK = {"y": 0, "dy": 1, "u": 2, "e": 3}


def canonical_term(term: Term) -> Term:
    """Factors sorted by (kind y, dy, u, e; channel; lag), equal signals merged into one power."""
    merged: list[Factor] = []
    for f in sorted(term, key=lambda f: (_KIND_RANK[f.kind], f.channel, f.lag)):
        last = merged[-1] if merged else None
        if last is not None and (last.kind, last.channel, last.lag) == (f.kind, f.channel, f.lag):
            merged[-1] = Factor(f.kind, f.channel, f.lag, last.power + f.power)
        else:
            merged.append(f)
    return tuple(merged)


def canonical_terms(terms: Sequence[Term], names: Sequence[str]) -> list[Term]:
    """Canonical forms of ``terms``; a SettingError naming both if two are the same product."""
    seen: dict[Term, int] = {}
    out = []
    for i, t in enumerate(terms):
        c = canonical_term(t)
        if c in seen:
            j = seen[c]
            raise SettingError(
                f"terms[{j}] {names[j]!r} and terms[{i}] {names[i]!r} are the same term "
                f"{term_name(c)}"
            )
        seen[c] = i
        out.append(c)
    return out


def parse_term(text: str, n_outputs: int | None = None, n_inputs: int | None = None) -> Term:
    """Parse a canonical term name (whitespace ignored) into its factors.

    Parameters
    ----------
    text : str
        The term name, e.g. ``"dy1[k-1]*u2[k-2]^2"`` or ``"1"``.
    n_outputs, n_inputs : int, optional
        Channel counts; a factor's channel must exist (``u``: inputs, others: outputs).  None
        leaves that kind of channel unchecked.

    Raises
    ------
    SettingError
        If the name is not in the canonical grammar or refers to a channel that does not exist.
    """
    if not isinstance(text, str):
        raise SettingError(f"terms must be strings, got {text!r}")
    compact = "".join(text.split())
    if compact == "1":
        return ()
    factors = []
    for piece in compact.split("*"):
        match = _FACTOR_RE.match(piece)
        if match is None:
            raise SettingError(f"terms: cannot parse factor {piece!r} of {text!r}")
        kind, channel, lag, power = match.groups()
        factor = Factor(kind, int(channel) - 1, int(lag), int(power) if power else 1)
        if factor.lag < 1 or factor.power < 1 or factor.channel < 0:
            raise SettingError(f"terms: factor {piece!r} of {text!r} needs lag, power, channel >= 1")
        if factor.name != piece:  # rejects leading zeros and a written ^1
            raise SettingError(f"terms: factor {piece!r} of {text!r} is not canonical")
        limit = n_inputs if kind == "u" else n_outputs
        if limit is not None and not 0 <= factor.channel < limit:
            raise SettingError(
                f"terms: channel {factor.channel + 1} of {piece!r} is outside 1..{limit}"
            )
        factors.append(factor)
    return tuple(factors)


def linear_factor(text: str, n_outputs: int, n_inputs: int) -> Factor | None:
    """The factor of a linear term (a single lagged signal to the power 1), else None.

    ``"u2[k-1]"`` gives ``Factor("u", 1, 1, 1)``; products, powers and the constant give None.

    Raises
    ------
    SettingError
        If ``text`` is not a term name (see :func:`parse_term`).
    """
    term = parse_term(text, n_outputs, n_inputs)
    if len(term) == 1 and term[0].power == 1:
        return term[0]
    return None
