"""One CSV writer for every sampled run (`icpg simulate`, the experiments): named columns, each
with its own number format.

    write_csv([Column("t", t, ".6f"), *matrix_columns("q", q, ".10g")], "out.csv")
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence, Union

import numpy as np


@dataclass(frozen=True)
class Column:
    """A CSV column: its header, its N values, and the format spec of a number ("" for text)."""

    name: str
    values: Sequence
    fmt: str = ".10g"

    def cells(self) -> list[str]:
        if not self.fmt:
            return [str(v) for v in self.values]
        return [format(float(v), self.fmt) for v in self.values]


def matrix_columns(prefix: str, values: np.ndarray, fmt: str = ".10g", start: int = 1) -> list[Column]:
    """One column per joint of `values` (N, n): prefix1..prefixn (numbered from `start`)."""
    values = np.asarray(values)
    return [Column(f"{prefix}{j + start}", values[:, j], fmt) for j in range(values.shape[1])]


def write_csv(columns: Sequence[Column], path: Union[str, Path, None] = None) -> str:
    """The CSV text (header line, then one line per row, '\\n' line ends); written to `path` when
    given. All columns must have the same length."""
    sizes = {len(c.values) for c in columns}
    if len(sizes) > 1:
        raise ValueError(f"columns have different lengths: {sorted(sizes)}")
    cells = [c.cells() for c in columns]
    lines = [",".join(c.name for c in columns)]
    lines += [",".join(row) for row in zip(*cells)]
    text = "\n".join(lines) + "\n"
    if path is not None:
        Path(path).write_text(text)
    return text
