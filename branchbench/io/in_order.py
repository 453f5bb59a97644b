"""Handing a channel's decoded batches on in time order, as :func:`branchbench.io.log_reader.read_log`'s
tables are sorted, without holding the channel: :class:`InOrder` holds back the last :data:`HOLD_ROWS` rows
and releases the rest sorted by ``t_s`` (stable: equal stamps keep the file's order).

A row stamped earlier than a row already released (messages out of order by more than the hold) cannot
be put in its place; it is released anyway and counted in ``late``, so that the reader of the stream knows
its order is not the sorted one.
"""

from __future__ import annotations

import math

import pandas as pd

HOLD_ROWS = 16_384
"""Rows held back per channel to restore the order of messages a little out of order (a few batches)."""


class InOrder:
    """Releases the rows pushed to it sorted by ``t_s``, all but the last ``hold`` (see the module)."""

    def __init__(self, hold: int = HOLD_ROWS) -> None:
        self.hold = hold
        self.held: pd.DataFrame | None = None
        self.last_released = -math.inf
        self.late = 0

    def push(self, part: pd.DataFrame) -> pd.DataFrame | None:
        """Add ``part`` (sorted by ``t_s``); returns the rows now released (None: none)."""
        if not len(part):
            return None
        t = part["t_s"].to_numpy()
        self.late += int((t < self.last_released).sum())
        held = self.held
        if held is None or not len(held):
            buf = part
        else:
            buf = pd.concat([held, part], ignore_index=True)
            if t[0] < held["t_s"].iat[-1]:
                buf = buf.sort_values("t_s", kind="stable").reset_index(drop=True)
        cut = len(buf) - self.hold
        if cut <= 0:
            self.held = buf
            return None
        out, self.held = buf.iloc[:cut], buf.iloc[cut:].reset_index(drop=True)
        self.last_released = float(out["t_s"].iat[-1])
        return out

    def flush(self) -> pd.DataFrame | None:
        """The rows still held (at the end of the file)."""
        out, self.held = self.held, None
        return out


__all__ = ["HOLD_ROWS", "InOrder"]
