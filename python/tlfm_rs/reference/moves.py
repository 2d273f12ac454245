"""Move blocking of the NAMPC twins: when each of the ``Nc`` input moves starts, and the future
inputs and their sensitivity to the moves."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tlfm_rs._validate import integer
from tlfm_rs.errors import SettingError

__all__ = ["check_moves", "input_trajectory", "move_sensitivity", "move_starts"]


def move_starts(blocks: Sequence[int]) -> list[int]:
    """Start step of each move: ``s_0 = 0``, ``s_m = sum(blocks[:m])``."""
    starts, step = [], 0
    for length in blocks:
        starts.append(step)
        step += int(length)
    return starts


def input_trajectory(
    u_prev: np.ndarray, du: np.ndarray, starts: Sequence[int], horizon: int
) -> np.ndarray:
    """Future inputs ``u(k+s)``, s = 0..horizon-1, from moves ``du`` (n_inputs, Nc).

    ``u_j(k+s) = u_j(k-1) + sum_{m : s_m <= s} du[j, m]``; the input is held after the last move.
    """
    u = np.empty((horizon, u_prev.shape[0]))
    level = u_prev.astype(float).copy()
    m = 0
    for s in range(horizon):
        while m < len(starts) and starts[m] == s:
            level = level + du[:, m]
            m += 1
        u[s] = level
    return u


def check_moves(
    horizon: int, n_moves: int, blocks: Sequence[int] | None
) -> tuple[int, list[int]]:
    """Validate horizon / moves / blocks; return the horizon and the move start steps."""
    horizon = integer(horizon, "horizon", 1)
    n_moves = integer(n_moves, "moves", 1)
    if n_moves > horizon:
        raise SettingError(f"moves (Nc = {n_moves}) must not exceed horizon (Np = {horizon})")
    if blocks is None:
        blocks = [1] * n_moves
    blocks = [integer(b, "blocks entries", 1) for b in blocks]
    if len(blocks) != n_moves:
        raise SettingError(f"blocks must hold Nc = {n_moves} lengths, got {len(blocks)}")
    if sum(blocks) > horizon:
        raise SettingError(f"sum(blocks) = {sum(blocks)} exceeds horizon = {horizon}")
    return horizon, move_starts(blocks)


def move_sensitivity(n_inputs: int, starts: Sequence[int], horizon: int) -> np.ndarray:
    """``d u_j(k+s) / d dU[v]`` as an array (horizon, n_inputs, n_inputs * Nc) of 0/1."""
    n_moves = len(starts)
    sens = np.zeros((horizon, n_inputs, n_inputs * n_moves))
    for j in range(n_inputs):
        for m, start in enumerate(starts):
            sens[start:, j, j * n_moves + m] = 1.0
    return sens
