"""One reporting style for every command: a short human table on stdout (the figures of OUT/summary.json that a
reader looks at first), units in the label's own column, never after a dash; the whole record in OUT/summary.json.

    scenario (a), CBF, lockstep
      min clearance (truth)                0.7765 m
      collided (truth)                     no
"""

from __future__ import annotations

import math
from typing import Any, Iterable

LABEL_WIDTH = 36


def fmt_value(v: Any) -> str:
    """A value as the tables show it: 4 significant digits, yes/no, '-' for missing (None, NaN)."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def format_rows(title: str, rows: Iterable[tuple[str, Any, str]]) -> str:
    """``title`` then one line per (label, value, unit); a missing value is '-' with no unit after it."""
    lines = [title]
    for label, value, unit in rows:
        val = value if isinstance(value, str) else fmt_value(value)
        lines.append(f"  {label:<{LABEL_WIDTH}} {val} {unit if val != '-' else ''}".rstrip())
    return "\n".join(lines)
