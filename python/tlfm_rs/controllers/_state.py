"""Pickling support for the compiled objects the Python controllers hold.

A :class:`tlfm_rs._core.Rls` is captured as plain data (forgetting factor, trace bound,
parameters, the factors ``U``, ``D`` of its covariance ``P = U diag(D) U^T`` and the update
counter) and rebuilt from it with ``Rls.from_factors``: the copy holds exactly those factors, so
its next update is bit-identical to the next update of the original.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["rls_from_state", "rls_state"]


def rls_state(rls: Any) -> dict[str, Any]:
    """Plain-data state of an RLS estimator (``theta``, the factors of ``P``, its settings)."""
    return {
        "n_params": int(rls.n_params),
        "forgetting": float(rls.forgetting),
        "trace_max": float(rls.trace_max),
        "theta": np.array(rls.theta, dtype=float),
        "u": np.array(rls.factors[0], dtype=float),
        "d": np.array(rls.factors[1], dtype=float),
        "n_updates": int(rls.n_updates),
        "type": type(rls),
    }


def rls_from_state(state: dict[str, Any]) -> Any:
    """An RLS estimator rebuilt from :func:`rls_state` (same ``theta``, factors and settings)."""
    cls = state["type"]
    return cls.from_factors(
        np.array(state["theta"], dtype=float),
        np.array(state["u"], dtype=float),
        np.array(state["d"], dtype=float),
        forgetting=state["forgetting"],
        trace_max=state["trace_max"],
        n_updates=state["n_updates"],
    )
