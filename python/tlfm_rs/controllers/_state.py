"""Pickling support for the compiled objects the Python controllers hold.

A :class:`tlfm_rs._core.Rls` is captured as plain data (size, forgetting factor, trace bound,
parameters and covariance) and rebuilt from it: ``Rls(n, p0=P, theta0=theta, ...)`` starts from
exactly that ``P`` and ``theta``, so the next update of the copy is bit-identical to the next
update of the original.  The update counter ``n_updates`` starts again from zero in the copy;
no controller reads it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["rls_from_state", "rls_state"]


def rls_state(rls: Any) -> dict[str, Any]:
    """Plain-data state of an RLS estimator (``theta``, ``P`` and its settings)."""
    return {
        "n_params": int(rls.n_params),
        "forgetting": float(rls.forgetting),
        "trace_max": float(rls.trace_max),
        "theta": np.array(rls.theta, dtype=float),
        "covariance": np.array(rls.covariance, dtype=float),
        "type": type(rls),
    }


def rls_from_state(state: dict[str, Any]) -> Any:
    """An RLS estimator rebuilt from :func:`rls_state` (same ``theta``, ``P`` and settings)."""
    cls = state["type"]
    return cls(
        state["n_params"],
        forgetting=state["forgetting"],
        p0=np.array(state["covariance"], dtype=float),
        trace_max=state["trace_max"],
        theta0=np.array(state["theta"], dtype=float),
    )
